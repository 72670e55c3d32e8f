# Series level: dynamic mask, DTM, nDSM and volumes; validation against tonnage; plots; provenance.


rule volume:
    input:
        aligned=get_all_aligned,
        shifts=get_all_shifts,
        pair_std=get_all_pair_std,
        qa=get_all_qa,
        grid="results/site/grid.json",
        aoi=AOI,
    output:
        table="results/volumes.csv",
        revisions="results/volumes_revisions.csv",
        per_date=directory("results/volume"),
        mask="results/mask/dynamic_mask.tif",
        mask_png="results/mask/dynamic_mask.png",
        piles="results/piles/piles.geojson",
        series="results/series.nc",
    params:
        volume=config["volume"],
        strict=config["strict"],
    log:
        "logs/volume/series.log",
    benchmark:
        "benchmarks/volume/series.tsv"
    threads: 2
    resources:
        mem_mb=4000,
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/volume.py"


rule validate:
    input:
        table="results/volumes.csv",
        measurements=MEASUREMENTS or [],
    output:
        report="results/validation/validation.json",
        plots=report(directory("results/validation/plots"), patterns=["{name}.png"],
                     caption="../workflow/report/validation.rst", category="Validation"),
    params:
        validate=config["validate"],
        seed=config["seed"],
        strict=config["strict"],
    log:
        "logs/validate/series.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/validate.py"


rule plots:
    input:
        table="results/volumes.csv",
        series="results/series.nc",
        listing="results/site/listing.json",
    output:
        series_png=report("results/plots/volume_series.png", caption="../workflow/report/volume.rst", category="Volumes"),
        qa_html=report("results/plots/qa_table.html", caption="../workflow/report/qa.rst", category="Volumes"),
        maps=report(directory("results/plots/maps"), patterns=["{date}.png"], caption="../workflow/report/maps.rst",
                    category="Maps"),
    log:
        "logs/plots/series.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/plots.py"


rule provenance:
    input:
        table="results/volumes.csv",
        site=get_site_inputs,
        listing="results/site/listing.json",
    output:
        provenance="results/provenance/provenance.json",
        config="results/provenance/config.yaml",
    log:
        "logs/provenance/series.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/provenance.py"
