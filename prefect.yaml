# Prefect deployments of the ucfnet flows (see docs/prefect.md).
#
#   prefect work-pool create ucfnet-local --type process     # once
#   prefect deploy --all                                      # from the repository root
#   prefect worker start --pool ucfnet-local                  # runs the scheduled ingest
#
# Run both from the repository root: the flows' paths (data/inbox, dvc.yaml, …) are relative to it.
name: ucfnet
prefect-version: 3.9.4

build: null
push: null

# The code is this checkout: each flow run starts in the worker's directory ($PWD, resolved at run time).
pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $PWD }}"

definitions:
  work_pool: &local_pool
    name: ucfnet-local
    work_queue_name: default
    job_variables: {}

deployments:
  - name: ucfnet-ingest
    description: Move new pairs from data/inbox into data/ingested, then start an adaptation round.
    entrypoint: flows/ingest.py:ingest_flow
    tags: [ucfnet, ingest]
    concurrency_limit: 1  # a slow adaptation round must not overlap the next scheduled ingest
    parameters:
      root: "."
      inbox: data/inbox
      target: data/ingested
      quarantine: data/quarantine
      run_pipeline: true
      track: true   # dvc add the accepted pairs (commit the .dvc files)
      push: false   # true: also dvc push them to the default remote
    schedules:
      - cron: "*/15 * * * *"
        timezone: UTC
        active: true
    work_pool: *local_pool

  - name: ucfnet-pipeline
    description: dvc repro, one Prefect task a stage (on demand).
    entrypoint: flows/pipeline.py:pipeline_flow
    tags: [ucfnet]
    parameters:
      root: "."
    work_pool: *local_pool

  - name: ucfnet-predict-shards
    description: Predict a large unlabelled set in shards on Dask (on demand; set checkpoint and dataset).
    entrypoint: flows/predict_shards.py:predict_shards_flow
    tags: [ucfnet, dask]
    parameters:
      root: "."
    work_pool: *local_pool
