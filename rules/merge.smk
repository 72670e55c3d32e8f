# Merged DSM per date: mean of the pair DSMs, count and std rasters, hole filling; per-date QA.


rule merge:
    input:
        dsms=get_date_pair_dsms,
        infos=get_date_pair_infos,
        pairs="results/pairs/{date}/pairs.json",
        grid="results/site/grid.json",
    output:
        dsm="results/dsm_merged/{date}.tif",
        counts="results/dsm_merged/{date}_count.tif",
        std="results/dsm_merged/{date}_std.tif",
        info="results/dsm_merged/{date}.json",
    params:
        merge=config["merge"],
    log:
        "logs/merge/{date}.log",
    benchmark:
        "benchmarks/merge/{date}.tsv"
    resources:
        mem_mb=2000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/merge.py"


rule merge_noba:
    input:
        dsms=get_date_pair_dsms_noba,
        pairs="results/pairs/{date}/pairs.json",
        grid="results/site/grid.json",
    output:
        dsm="results/dsm_noba_merged/{date}.tif",
        counts="results/dsm_noba_merged/{date}_count.tif",
        std="results/dsm_noba_merged/{date}_std.tif",
        info="results/dsm_noba_merged/{date}.json",
    params:
        merge=config["merge"],
    log:
        "logs/merge_noba/{date}.log",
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
