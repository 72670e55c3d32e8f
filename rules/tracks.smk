# Feature tracks (paper 3.1): SIFT keypoints per scene, matches and union-find tracks per date.


rule features:
    # One job per date, its scenes on the job's threads: one process start-up (~0.5 s of CPU) a date instead
    # of a scene, and no core idle between scenes; the keypoints stay one file per scene in the folder.
    input:
        images=get_date_images,
        rpcs=get_date_rpcs,
        aoi=AOI,
        ground="results/ground/{date}.json",
    output:
        features=directory("results/features/{date}"),
    params:
        scenes=get_date_scene_files,
        features=config["features"],
    log:
        "logs/features/{date}.log",
    benchmark:
        "benchmarks/features/{date}.tsv"
    threads: 2
    resources:
        mem_mb=3000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/features.py"


rule tracks:
    input:
        features="results/features/{date}",
        rpcs=get_date_rpcs,
        inventory="results/inventory/{date}.json",
        aoi=AOI,
    output:
        tracks="results/tracks/{date}/tracks.npz",
        stats="results/tracks/{date}/matches.json",
    params:
        scenes=list_date_scenes,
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
