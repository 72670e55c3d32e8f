# SLURM cluster (needs snakemake-executor-plugin-slurm): `snakemake --profile workflow/profiles/slurm`
executor: slurm
jobs: 100
latency-wait: 60
rerun-triggers: [mtime, params, input]
keep-going: true
default-resources:
  slurm_partition: "normal"
  runtime: 60
  mem_mb: 2000
  cpus_per_task: 1
set-resources:
  stereo:
    mem_mb: 4000
    cpus_per_task: 2
    runtime: 30
  features:
    mem_mb: 3000
    cpus_per_task: 2
  tracks:
    mem_mb: 3000
    cpus_per_task: 2
  bundle:
    mem_mb: 3000
    cpus_per_task: 1
  merge:
    cpus_per_task: 2
  volume:
    mem_mb: 8000
