# Feature tracks (paper 3.1): SIFT keypoints per scene, matches and union-find tracks per date.


rule features:
    input:
        image=get_scene_image,
        rpc=get_scene_rpc,
        aoi=AOI,
        ground="results/ground/{date}.json",
    output:
        features="results/features/{date}/{scene}.npz",
    params:
        features=config["features"],
    log:
        "logs/features/{date}/{scene}.log",
    benchmark:
        "benchmarks/features/{date}/{scene}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/features.py"


rule tracks:
    input:
        features=get_date_features,
        rpcs=get_date_rpcs,
        inventory="results/inventory/{date}.json",
        aoi=AOI,
    output:
        tracks="results/tracks/{date}/tracks.npz",
        stats="results/tracks/{date}/matches.json",
    params:
        matching=config["matching"],
        height_range_m=config["height_range_m"],
        seed=config["seed"],
    log:
        "logs/tracks/{date}.log",
    benchmark:
        "benchmarks/tracks/{date}.tsv"
    threads: 2
    resources:
        mem_mb=3000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/tracks.py"
