# Prefect deployments of the ucfnet flows (see docs/prefect.md).
#
#   prefect work-pool create ucfnet-local --type process     # once
#   prefect deploy --all                                      # from the repository root
#   prefect worker start --pool ucfnet-local                  # runs the scheduled ingest and the triggered pipeline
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
    description: Move new pairs from data/inbox into data/ingested; the event it emits starts the pipeline.
    entrypoint: flows/ingest.py:ingest_flow
    tags: [ucfnet, ingest]
    concurrency_limit: 1  # one ingest at a time: a slow one is not overlapped by the next scheduled run
    parameters:
      root: "."
      inbox: data/inbox
      target: data/ingested
      quarantine: data/quarantine
      # false: the ingest does not run the pipeline itself; its ucfnet.ingest.pairs-added event starts
      # the ucfnet-pipeline deployment through the trigger below (true would run it inside the ingest)
      run_pipeline: false
      track: true   # dvc add the accepted pairs (commit the .dvc files)
      push: false   # true: also dvc push them to the default remote
    schedules:
      - cron: "*/15 * * * *"
        timezone: UTC
        active: true
    work_pool: *local_pool

  - name: ucfnet-pipeline
    description: dvc repro, one Prefect task a stage (on demand, and when an ingest adds pairs to data/ingested).
    entrypoint: flows/pipeline.py:pipeline_flow
    tags: [ucfnet]
    concurrency_limit: 1  # DVC locks the repository: a second triggered round waits for the first
    parameters:
      root: "."
    # Runs that start on arrival: flows/ingest.py emits ucfnet.ingest.pairs-added, resource
    # ucfnet.dataset.<target folder>, when it adds pairs (payload: count, pair_ids). The label
    # ucfnet.pipeline-started is "true" when that ingest run starts the pipeline itself (run_pipeline),
    # so it never starts two. flows/serve.py serves this same trigger (this file is its one definition).
    triggers:
      - name: ucfnet-pipeline-on-new-pairs
        description: Start an adaptation round when an ingest adds pairs to data/ingested.
        type: event
        enabled: true
        match:
          prefect.resource.id: ucfnet.dataset.data/ingested
          ucfnet.pipeline-started: "false"
        expect: [ucfnet.ingest.pairs-added]
        posture: Reactive
        threshold: 1
        within: 0
        parameters:
          force: [target_manifests]  # rescan the targets, as flows.ingest's DEFAULT_REFRESH
    work_pool: *local_pool

  - name: ucfnet-predict-shards
    description: Predict a large unlabelled set in shards on Dask (on demand; set checkpoint and dataset).
    entrypoint: flows/predict_shards.py:predict_shards_flow
    tags: [ucfnet, dask]
    parameters:
      root: "."
    work_pool: *local_pool
