# Date-wise bundle adjustment of the RPCs (paper 3.1, eq. 1-2) and the refined RPCs.


rule bundle:
    input:
        tracks="results/tracks/{date}/tracks.npz",
        rpcs=get_date_rpcs,
        inventory="results/inventory/{date}.json",
    output:
        rpc_dir=directory("results/bundle/{date}/rpc"),
        report="results/bundle/{date}/report.json",
    params:
        bundle=config["bundle"],
        height_range_m=config["height_range_m"],
    log:
        "logs/bundle/{date}.log",
    benchmark:
        "benchmarks/bundle/{date}.tsv"
    threads: 2
    resources:
        mem_mb=3000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/bundle.py"
