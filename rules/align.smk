# Multi-date alignment: 3-D translation of each date's DSM onto the reference date (max NCC).
# The reference is chosen at run time from the QA of the dates up to this one (the first usable).


rule align:
    input:
        dsm="results/dsm_merged/{date}.tif",
        qa=get_reference_qa,
        candidates=get_reference_dsms,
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
