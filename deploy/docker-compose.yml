# howto3d on one machine with Docker Compose (docs/deployment.md):
#   htpasswd -c deploy/htpasswd admin          # or: printf 'admin:%s\n' "$(openssl passwd -apr1)" > deploy/htpasswd
#   export DAGSTER_PG_PASSWORD='a long random password'
#   docker compose -f deploy/docker-compose.yml up -d --build
#   open http://HOST:8080 (basic auth)
# Services: postgres (the Dagster instance), code-location (gRPC code server; runs execute in it),
# webserver and daemon (same image, other commands) and proxy (nginx with basic auth): the only
# service that publishes a port. The Dagster UI has no login and can launch runs: never publish it.
# Optional Dask cluster: HOWTO3D_EXECUTOR=dask HOWTO3D_DASK_SCHEDULER=tcp://dask-scheduler:8786
#   docker compose -f deploy/docker-compose.yml --profile dask up -d --scale dask-worker=2
name: howto3d

x-howto3d: &howto3d
  build:
    context: ..
    dockerfile: Dockerfile
  image: howto3d:0.1.0
  restart: unless-stopped
  environment:
    HOWTO3D_STORE: /store
    HOWTO3D_DATA: /data
    # `docker compose exec code-location howto3d run` then records its runs in the same PostgreSQL
    HOWTO3D_DAGSTER_STORAGE: postgres
    HOWTO3D_EXECUTOR: ${HOWTO3D_EXECUTOR:-local}
    HOWTO3D_DASK_SCHEDULER: ${HOWTO3D_DASK_SCHEDULER:-}
    HF_HUB_OFFLINE: "1"
    DAGSTER_HOME: /opt/dagster/dagster_home
    DAGSTER_PG_HOST: postgres
    DAGSTER_PG_PORT: "5432"
    DAGSTER_PG_USERNAME: ${DAGSTER_PG_USERNAME:-dagster}
    DAGSTER_PG_PASSWORD: ${DAGSTER_PG_PASSWORD:?set DAGSTER_PG_PASSWORD}
    DAGSTER_PG_DB: ${DAGSTER_PG_DB:-dagster}
  # The same paths in every container: the artifact store and the data root are shared.
  volumes:
    - store:/store
    - data:/data
    - dagster-home:/opt/dagster/dagster_home  # compute logs, written by runs and read by the webserver
    - ./dagster.yaml:/opt/dagster/dagster_home/dagster.yaml:ro
    - ./workspace.yaml:/app/deploy/workspace.yaml:ro

services:
  postgres:
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: ${DAGSTER_PG_USERNAME:-dagster}
      POSTGRES_PASSWORD: ${DAGSTER_PG_PASSWORD:?set DAGSTER_PG_PASSWORD}
      POSTGRES_DB: ${DAGSTER_PG_DB:-dagster}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U \"$$POSTGRES_USER\" -d \"$$POSTGRES_DB\""]
      interval: 5s
      timeout: 5s
      retries: 20

  code-location:
    <<: *howto3d
    # the image's default command: dagster code-server start -h 0.0.0.0 -p 4000 -m assets.location
    expose: ["4000"]
    healthcheck:
      test: ["CMD", "dagster", "api", "grpc-health-check", "-p", "4000"]
      interval: 10s
      timeout: 10s
      retries: 30
    depends_on:
      postgres:
        condition: service_healthy

  webserver:
    <<: *howto3d
    command: ["dagster-webserver", "-h", "0.0.0.0", "-p", "3000", "-w", "/app/deploy/workspace.yaml"]
    expose: ["3000"]  # to the proxy only; no `ports:`
    depends_on:
      postgres:
        condition: service_healthy
      code-location:
        condition: service_healthy

  daemon:
    <<: *howto3d
    command: ["dagster-daemon", "run", "-w", "/app/deploy/workspace.yaml"]
    depends_on:
      postgres:
        condition: service_healthy
      code-location:
        condition: service_healthy

  proxy:
    image: nginx:1.27-alpine
    restart: unless-stopped
    ports:
      - "8080:80"
    volumes:
      - ./nginx.conf:/etc/nginx/conf.d/default.conf:ro
      # created by you (see the top of this file); compose refuses to start without it
      - type: bind
        source: ./htpasswd
        target: /etc/nginx/htpasswd
        read_only: true
        bind:
          create_host_path: false
    depends_on:
      - webserver

  dask-scheduler:
    <<: *howto3d
    profiles: ["dask"]
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    expose: ["8786"]

  dask-worker:
    <<: *howto3d
    profiles: ["dask"]
    # one single-threaded process per container (Dagster is not thread-safe); scale with --scale
    # the preload imports torch, COLMAP and the asset graph as the worker starts, and undoes the nanny's
    # MALLOC_TRIM_THRESHOLD_ (torch 3x slower under it; howto3d/dask_worker.py)
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nthreads", "1", "--nworkers", "1",
              "--preload", "howto3d.dask_worker"]
    depends_on:
      - dask-scheduler

volumes:
  pgdata:
  dagster-home:
  # Local volumes by default. For several machines, put them on NFS, the same export everywhere, e.g.
  #   store:
  #     driver_opts: {type: nfs, o: "addr=NFS_HOST,rw,nfsvers=4", device: ":/exports/howto3d/store"}
  store:
  data:
