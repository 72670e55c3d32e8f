# Pair selection (a checkpoint: the pair list is known only after it) and one DSM per pair.


checkpoint pairs:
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
    # rpcset: "dsm" = the date's refined RPCs, "dsm_noba" = the delivered ones (noba_std: true)
    input:
        images=get_pair_images,
        rpcs=get_pair_rpc_inputs,
        report="results/bundle/{date}/report.json",
        grid="results/site/grid.json",
        aoi=AOI,
        ground="results/ground/{date}.json",
    output:
        dsm="results/{rpcset}/{date}/{pair}.tif",
        info="results/{rpcset}/{date}/{pair}.json",
    params:
        rpcs=get_pair_rpc_files,
        stereo=config["stereo"],
        height_range_m=config["height_range_m"],
    log:
        "logs/stereo/{rpcset}/{date}/{pair}.log",
    benchmark:
        "benchmarks/stereo/{rpcset}/{date}/{pair}.tsv"
    threads: 2
    resources:
        mem_mb=4000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/stereo.py"
