"""stockvol: stockpile volume monitoring from time series of SkySat multi-view stereo.

Implements Marí, de Franchis, Meinhardt-Llopis & Facciolo (2021), *Automatic Stockpile Volume
Monitoring using Multi-view Stereo from SkySat Imagery*, as a set of small stage modules
(pure functions on arrays) driven by a Snakemake workflow.
"""

from __future__ import annotations

__version__ = "0.1.0"
