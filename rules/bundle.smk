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
    # One thread: the adjustment has no parallel part, and Snakemake sets OPENBLAS_NUM_THREADS to the job's
    # threads: with 2, each refined RPC's fit (np.linalg.lstsq on 4008 x 39, 56 calls) waits on the second BLAS
    # thread, 1.4 s -> 15.5 s of the job when the machine is loaded (BENCHMARKS, issue #12 session 9).
    threads: 1
    resources:
        mem_mb=3000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/bundle.py"
