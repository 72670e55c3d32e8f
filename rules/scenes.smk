# Scene ingestion: per-date inventory, and the site-wide output grid.


rule inventory:
    input:
        images=get_date_images,
        rpcs=get_date_rpcs,
        aoi=AOI,
        ground="results/ground/{date}.json",
    output:
        inventory="results/inventory/{date}.json",
    params:
        site_dir=get_site_dir,
    log:
        "logs/inventory/{date}.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/inventory.py"


rule grid:
    input:
        aoi=AOI,
    output:
        grid="results/site/grid.json",
    params:
        grid=config["grid"],
    log:
        "logs/grid/site.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/grid.py"


rule listing:
    input:
        aoi=AOI,
    output:
        listing="results/site/listing.json",
    params:
        site_dir=get_site_dir,
        problems=get_listing_problems,
        dates=DATES,
    log:
        "logs/listing/site.log",
    conda:
        "../envs/stockvol.yaml"
    script:
        "../workflow/scripts/listing.py"
