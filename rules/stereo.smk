# Pair selection, then one job per date computing the DSM of every selected pair (one file each).


rule pairs:
    input:
        inventory="results/inventory/{date}.json",
        report="results/bundle/{date}/report.json",
        rpc_dir="results/bundle/{date}/rpc",
        aoi=AOI,
    output:
        pairs="results/pairs/{date}/pairs.json",
    params:
        pairs=config["pairs"],
    log:
        "logs/pairs/{date}.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/pairs.py"


rule stereo:
    # rpcset: "dsm" = the date's refined RPCs, "dsm_noba" = the delivered ones (noba_std: true).
    # One job per date, its pairs on the job's threads: one process start-up (~1 s of imports) a date
    # instead of a pair, each scene read once; the pair DSMs stay one file each in the folder.
    input:
        images=get_date_images,
        rpcs=get_date_rpc_inputs,
        pairs="results/pairs/{date}/pairs.json",
        report="results/bundle/{date}/report.json",
        grid="results/site/grid.json",
        aoi=AOI,
        ground="results/ground/{date}.json",
    output:
        dsms=directory("results/{rpcset}/{date}"),
    params:
        images=get_date_image_files,
        rpcs=get_date_rpc_files,
        stereo=config["stereo"],
        height_range_m=config["height_range_m"],
    log:
        "logs/stereo/{rpcset}/{date}.log",
    benchmark:
        "benchmarks/stereo/{rpcset}/{date}.tsv"
    threads: 2
    resources:
        mem_mb=4000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/stereo.py"
