# Multi-date alignment: 3-D translation of each date's DSM onto the reference date (max NCC).


rule align:
    input:
        dsm="results/dsm_merged/{date}.tif",
        reference=get_reference_dsm,
    output:
        dsm="results/aligned/{date}.tif",
        shift="results/aligned/{date}.json",
    params:
        align=config["align"],
    log:
        "logs/align/{date}.log",
    benchmark:
        "benchmarks/align/{date}.tsv"
    resources:
        mem_mb=2000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/align.py"
