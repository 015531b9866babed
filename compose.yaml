# flatten-service on a Dask cluster: one scheduler, worker containers, two API replicas
# that share the cluster and one job store (PostgreSQL: records, inputs and results, so a
# replica may run on any host; docs/deployment.md, "Several hosts").
#   docker build -t flatten-service .
#   docker compose up --scale worker=2
#   curl -s localhost:8000/readyz; curl -s localhost:8001/readyz
# Size: one worker process per core (--nthreads 1: the solver is single-threaded, and
# one thread per process keeps one big mesh from starving another), memory-limit from the
# README's "Sizing" (about 1.4 GB per million faces of the largest mesh accepted).
services:
  scheduler:
    image: flatten-service
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    expose: ["8786"]

  worker:
    image: flatten-service
    command: ["dask", "worker", "tcp://scheduler:8786", "--nworkers", "2", "--nthreads", "1",
              "--memory-limit", "4GiB", "--no-dashboard"]
    environment:
      # CHOLMOD's OpenMP loops ignore OMP_NUM_THREADS (set by Dask's nanny); this caps
      # them at one thread per worker process (README, Solver, "Threads").
      OMP_THREAD_LIMIT: "1"
    depends_on: [scheduler]
    deploy:
      replicas: 2

  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: flatten
      POSTGRES_PASSWORD: change-me
      POSTGRES_DB: flatten
    volumes: ["pgdata:/var/lib/postgresql/data"]
    expose: ["5432"]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "flatten", "-d", "flatten"]
      interval: 5s
      timeout: 5s
      retries: 10

  api:
    image: flatten-service
    environment:
      FLATTEN_DASK_SCHEDULER: tcp://scheduler:8786
      FLATTEN_JOB_STORE: postgresql://flatten:change-me@postgres:5432/flatten
      # only this replica's progress files (the jobs themselves are in PostgreSQL)
      FLATTEN_DATA_DIR: /data
      FLATTEN_API_KEYS: change-me
      FLATTEN_RESULT_TTL_S: "86400"
      FLATTEN_LEASE_S: "30"
    ports: ["8000-8001:8000"]
    depends_on:
      scheduler: {condition: service_started}
      postgres: {condition: service_healthy}
    deploy:
      replicas: 2

volumes:
  pgdata:
