# Production Dagster instance for deploy/docker-compose.yml (DAGSTER_HOME=/opt/dagster/dagster_home in
# every container). Runs, events and schedules in PostgreSQL; every connection field is read from the
# environment when the instance starts, so no password is written here, in the image or in the store.
# On Kubernetes the Helm chart writes its own instance from deploy/helm-values.yaml instead.
storage:
  postgres:
    postgres_db:
      hostname:
        env: DAGSTER_PG_HOST
      port:
        env: DAGSTER_PG_PORT
      username:
        env: DAGSTER_PG_USERNAME
      password:
        env: DAGSTER_PG_PASSWORD
      db_name:
        env: DAGSTER_PG_DB
      # SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3; dagster-postgres ships psycopg2.
      scheme: postgresql+psycopg2

# Runs start in the code-location container (the code server spawns the run process there).
run_launcher:
  module: dagster
  class: DefaultRunLauncher

# The daemon dequeues runs. Its limits are in `concurrency: runs:` below (Dagster forbids giving them
# in both places); they are the ones howto3d writes into a store's own dagster.yaml
# (howto3d/runner.py instance_yaml): one per-car and one grounding run at a time, since those fan in
# over everything. Raise max_concurrent_runs with the machine: each run uses up to HOWTO3D_WORKERS processes.
run_coordinator:
  module: dagster.core.run_coordinator
  class: QueuedRunCoordinator

concurrency:
  runs:
    max_concurrent_runs: 2
    tag_concurrency_limits:
      - key: "howto3d/stage"
        value: "car"
        limit: 1
      - key: "howto3d/stage"
        value: "grounding"
        limit: 1

# Runs whose process died (a killed container) are marked failed instead of staying STARTED.
run_monitoring:
  enabled: true
  start_timeout_seconds: 300
  poll_interval_seconds: 60

telemetry:
  enabled: false
