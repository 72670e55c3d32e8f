# One node, two cores: `snakemake --profile workflow/profiles/local`
cores: 2
jobs: 2
rerun-triggers: [mtime, params, input]
printshellcmds: true
keep-going: true
