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
        ground_alt_m=config["ground_alt_m"],
    log:
        "logs/pairs/{date}.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/pairs.py"


rule stereo:
    input:
        images=get_pair_images,
        rpc_dir="results/bundle/{date}/rpc",
        report="results/bundle/{date}/report.json",
        grid="results/site/grid.json",
        aoi=AOI,
    output:
        dsm="results/dsm/{date}/{pair}.tif",
        info="results/dsm/{date}/{pair}.json",
    params:
        stereo=config["stereo"],
        height_range_m=config["height_range_m"],
        ground_alt_m=config["ground_alt_m"],
    log:
        "logs/stereo/{date}/{pair}.log",
    benchmark:
        "benchmarks/stereo/{date}/{pair}.tsv"
    threads: 2
    resources:
        mem_mb=4000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/stereo.py"


rule stereo_noba:
    input:
        images=get_pair_images,
        rpcs=get_pair_rpcs_delivered,
        report="results/bundle/{date}/report.json",
        grid="results/site/grid.json",
        aoi=AOI,
    output:
        dsm="results/dsm_noba/{date}/{pair}.tif",
        info="results/dsm_noba/{date}/{pair}.json",
    params:
        stereo=config["stereo"],
        height_range_m=config["height_range_m"],
        ground_alt_m=config["ground_alt_m"],
    log:
        "logs/stereo_noba/{date}/{pair}.log",
    benchmark:
        "benchmarks/stereo_noba/{date}/{pair}.tsv"
    threads: 2
    resources:
        mem_mb=4000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/stereo.py"
