"""The one error class for bad inputs.

Every stage raises :class:`InputError` (or a subclass such as :class:`stockvol.rpc.RPCError`) for a
missing, malformed or implausible input file; the message names the file and the reason.  The
Snakemake scripts catch it at the stage boundary and turn it into an excluded scene or a flagged
date; only a bad site-wide input (AOI, ``measurements.csv``, config) stops the run.
"""

from __future__ import annotations


class InputError(ValueError):
    """A bad input file; the message names the file and the reason."""
