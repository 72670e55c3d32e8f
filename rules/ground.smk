# The ground height of each date: the AOI's property, else the config's, else estimated from tie points.


rule ground:
    input:
        scenes=get_ground_scenes,
        aoi=AOI,
    output:
        ground="results/ground/{date}.json",
    params:
        site_dir=get_site_dir,
        ground=config["ground"],
        matching=config["matching"],
        bundle=config["bundle"],
        ground_alt_m=config["ground_alt_m"],
        seed=config["seed"],
    log:
        "logs/ground/{date}.log",
    benchmark:
        "benchmarks/ground/{date}.tsv"
    resources:
        mem_mb=2000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/ground.py"
