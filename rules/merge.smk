# Merged DSM per date: mean of the pair DSMs, count and std rasters, hole filling; per-date QA.


rule merge:
    # rpcset: "dsm" = the pair DSMs of the refined RPCs, "dsm_noba" = of the delivered ones
    input:
        dsms="results/{rpcset}/{date}",
        pairs="results/pairs/{date}/pairs.json",
        grid="results/site/grid.json",
    output:
        dsm="results/{rpcset}_merged/{date}.tif",
        counts="results/{rpcset}_merged/{date}_count.tif",
        std="results/{rpcset}_merged/{date}_std.tif",
        info="results/{rpcset}_merged/{date}.json",
    params:
        merge=config["merge"],
    log:
        "logs/merge/{rpcset}/{date}.log",
    benchmark:
        "benchmarks/merge/{rpcset}/{date}.tsv"
    threads: 2
    resources:
        mem_mb=2000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/merge.py"


rule qa:
    input:
        inventory="results/inventory/{date}.json",
        bundle="results/bundle/{date}/report.json",
        pairs="results/pairs/{date}/pairs.json",
        merge="results/dsm_merged/{date}.json",
        noba=get_noba_info,
    output:
        qa="results/qa/{date}.json",
    log:
        "logs/qa/{date}.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/qa.py"
