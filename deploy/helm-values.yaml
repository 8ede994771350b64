# Values for Dagster's official Helm chart (dagster/dagster, chart version = the Dagster version,
# 1.13.27 here), for howto3d on Kubernetes: one pod per run (K8sRunLauncher). docs/deployment.md:
#   kubectl create namespace howto3d
#   kubectl -n howto3d create secret generic howto3d-postgresql --from-literal=postgresql-password='...'
#   kubectl -n howto3d apply -f howto3d-shared-pvc.yaml     # ReadWriteMany (NFS / EFS), see the docs
#   helm repo add dagster https://dagster-io.github.io/helm
#   helm install howto3d dagster/dagster --version 1.13.27 -n howto3d -f deploy/helm-values.yaml
# Replace REGISTRY/howto3d:0.1.0 with where you pushed the image of ../Dockerfile, and the PostgreSQL
# host, user and database with yours. No password is written here: it comes from the secret above.

global:
  # the existing secret holding the PostgreSQL password under the key `postgresql-password`
  postgresqlSecretName: howto3d-postgresql

# the secret is yours (created above), not the chart's
generatePostgresqlPasswordSecret: false

# An external PostgreSQL (a managed database or one you run). The chart's own in-cluster postgresql
# subchart (postgresql.enabled: true) is meant for trying the chart out.
postgresql:
  enabled: false
  postgresqlHost: postgres.example.internal
  postgresqlUsername: dagster
  postgresqlDatabase: dagster
  # SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3; dagster-postgres ships psycopg2.
  postgresqlScheme: postgresql+psycopg2
  service:
    port: 5432

dagster-user-deployments:
  enabled: true
  deployments:
    - name: howto3d
      image:
        repository: REGISTRY/howto3d
        tag: "0.1.0"
        pullPolicy: IfNotPresent
      # runs `dagster code-server start -h 0.0.0.0 -p 4000 -m assets.location` (the image's default command);
      # `dagsterApiGrpcArgs: ["-m", "assets.location"]` would run `dagster api grpc` instead
      codeServerArgs: ["-m", "assets.location"]
      port: 4000
      # run pods get this deployment's env, volumes and mounts (the run launcher below names them too)
      includeConfigInLaunchedRuns:
        enabled: true
      env:
        - name: HOWTO3D_STORE
          value: /store
        - name: HOWTO3D_DATA
          value: /data
        - name: HF_HUB_OFFLINE
          value: "1"
      volumes:
        - name: howto3d-shared
          persistentVolumeClaim:
            claimName: howto3d-shared
      volumeMounts:
        - name: howto3d-shared
          mountPath: /store
          subPath: store
        - name: howto3d-shared
          mountPath: /data
          subPath: data
      resources:
        requests:
          cpu: 500m
          memory: 2Gi

runLauncher:
  type: K8sRunLauncher
  config:
    k8sRunLauncher:
      # the same shared volume and variables in every run pod
      envVars:
        - HOWTO3D_STORE=/store
        - HOWTO3D_DATA=/data
        - HF_HUB_OFFLINE=1
      volumes:
        - name: howto3d-shared
          persistentVolumeClaim:
            claimName: howto3d-shared
      volumeMounts:
        - name: howto3d-shared
          mountPath: /store
          subPath: store
        - name: howto3d-shared
          mountPath: /data
          subPath: data
      # one run = one pod with HOWTO3D_WORKERS step processes (default: its cores, at most 8)
      resources:
        requests:
          cpu: "2"
          memory: 8Gi

# The UI has no login and can launch runs: a ClusterIP service only, no ingress from this chart.
# Reach it with `kubectl port-forward`, or put an authenticating ingress in front
# (oauth2-proxy, your ingress controller's basic or OIDC auth) that you configure yourself.
dagsterWebserver:
  image:
    repository: REGISTRY/howto3d
    tag: "0.1.0"
    pullPolicy: IfNotPresent
  service:
    type: ClusterIP
    port: 80

ingress:
  enabled: false

dagsterDaemon:
  enabled: true
  image:
    repository: REGISTRY/howto3d
    tag: "0.1.0"
    pullPolicy: IfNotPresent
  # the queue of deploy/dagster.yaml and of a store's own dagster.yaml (howto3d/runner.py)
  runCoordinator:
    enabled: true
    type: QueuedRunCoordinator
    config:
      queuedRunCoordinator:
        maxConcurrentRuns: 4
        tagConcurrencyLimits:
          - key: "howto3d/stage"
            value: "car"
            limit: 1
          - key: "howto3d/stage"
            value: "grounding"
            limit: 1
  runMonitoring:
    enabled: true

telemetry:
  enabled: false
