-- The job store's queries on PostgreSQL (service.jobs_pg.PostgresJobStore): the same
-- names as sqlite.sql, so service.jobs.JobStoreBase holds the logic once. Parameters are
-- %(named)s; :now from the caller is ignored (times come from flatten_now(), the
-- database's clock) except where a query says so. Tables: migrations/ (0001_jobs.sql).

-- name: get_job
-- One job by id.
SELECT * FROM flatten_jobs WHERE id = %(id)s;

-- name: find_by_key
-- The job made under an (already client-scoped) Idempotency-Key.
SELECT * FROM flatten_jobs WHERE idempotency_key = %(key)s;

-- name: insert_job
-- A new queued job; nothing (no row) when its key is taken, also by a concurrent insert
-- (which this one waits for: the UNIQUE index decides).
INSERT INTO flatten_jobs (id, status, idempotency_key, request_digest, params, created_at,
                          client)
VALUES (%(id)s, 'queued', %(key)s, %(digest)s, %(params)s::jsonb, flatten_now(), %(client)s)
ON CONFLICT (idempotency_key) DO NOTHING
RETURNING *;

-- name: claim_job
-- Lease the next queued job: from the client with the fewest running jobs, then the
-- oldest. Rows another store is locking are skipped, never waited for.
WITH running AS (
    SELECT client, COUNT(*) AS n FROM flatten_jobs WHERE status = 'running' GROUP BY client
), next AS (
    SELECT q.id FROM flatten_jobs AS q
    LEFT JOIN running AS r ON r.client IS NOT DISTINCT FROM q.client
    WHERE q.status = 'queued'
    ORDER BY COALESCE(r.n, 0), q.created_at, q.id
    LIMIT 1
    FOR UPDATE OF q SKIP LOCKED
)
UPDATE flatten_jobs AS j
SET status = 'running', started_at = flatten_now(), owner = %(owner)s,
    lease_until = flatten_now() + %(lease_s)s, attempts = j.attempts + 1
FROM next WHERE j.id = next.id
RETURNING j.*;

-- name: renew_leases
-- Extend the leases of this store's running jobs.
UPDATE flatten_jobs SET lease_until = flatten_now() + %(lease_s)s
WHERE owner = %(owner)s AND status = 'running' AND id = ANY(%(ids)s);

-- name: set_progress
-- This store's running job's fraction done and stage.
UPDATE flatten_jobs SET progress = %(progress)s, stage = %(stage)s
WHERE id = %(id)s AND status = 'running' AND owner = %(owner)s;

-- name: finish_job
-- A queued job, or this store's running one, ends (succeeded, failed or cancelled) and
-- starts to expire. A job another store has taken since (this one's lease ran out) is
-- not this store's to end: no row.
UPDATE flatten_jobs
SET status = %(status)s, finished_at = flatten_now(), expires_at = flatten_now() + %(ttl_s)s,
    error = %(error)s::jsonb, lease_until = NULL,
    progress = CASE WHEN %(status)s = 'succeeded' THEN 1.0 ELSE progress END
WHERE id = %(id)s AND (status = 'queued' OR (status = 'running' AND owner = %(owner)s))
RETURNING *;

-- name: cancel_job
-- A queued job is cancelled at once; a running one is flagged for its runner.
UPDATE flatten_jobs SET
    status = CASE WHEN status = 'queued' THEN 'cancelled' ELSE status END,
    finished_at = CASE WHEN status = 'queued' THEN flatten_now() ELSE finished_at END,
    expires_at = CASE WHEN status = 'queued' THEN flatten_now() + %(ttl_s)s
                      ELSE expires_at END,
    cancel_requested = (cancel_requested OR status = 'running')
WHERE id = %(id)s
RETURNING *;

-- name: delete_finished
-- Remove a finished job's record (its files go with it: ON DELETE CASCADE).
DELETE FROM flatten_jobs WHERE id = %(id)s AND status IN ('succeeded', 'failed', 'cancelled')
RETURNING id;

-- name: release_job
-- Put this store's running job back in the queue; %(uncount)s 1 takes its claim back.
UPDATE flatten_jobs SET status = 'queued', owner = NULL, lease_until = NULL, progress = NULL,
       attempts = attempts - %(uncount)s
WHERE id = %(id)s AND status = 'running' AND owner = %(owner)s
RETURNING *;

-- name: cancel_requested
-- Those of %(ids)s that run and whose cancellation was asked for.
SELECT id FROM flatten_jobs
WHERE cancel_requested AND status = 'running' AND id = ANY(%(ids)s);

-- name: requeue_orphans
-- Other stores' running jobs whose lease ran out (their service died) go back to the
-- queue; this store's own are its runner's to release.
UPDATE flatten_jobs SET status = 'queued', owner = NULL, lease_until = NULL, progress = NULL
WHERE status = 'running' AND lease_until < flatten_now()
  AND owner IS DISTINCT FROM %(owner)s
RETURNING id;

-- name: expire_jobs
-- Delete finished jobs past their expiry (at the time given, else the database's now).
DELETE FROM flatten_jobs
WHERE expires_at IS NOT NULL AND expires_at < COALESCE(%(at)s::float8, flatten_now())
RETURNING id;

-- name: count_by_status
-- Jobs by status (for /metrics).
SELECT status, COUNT(*) AS n FROM flatten_jobs GROUP BY status;

-- name: active_count
-- Queued and running jobs of one client (of every client when %(client)s is NULL).
SELECT COUNT(*) AS n FROM flatten_jobs
WHERE status IN ('queued', 'running') AND (%(client)s::text IS NULL OR client = %(client)s);

-- name: put_file
-- Store (or replace) one of a job's files.
INSERT INTO flatten_job_files (job_id, name, data) VALUES (%(id)s, %(name)s, %(data)s)
ON CONFLICT (job_id, name) DO UPDATE SET data = EXCLUDED.data;

-- name: get_file
-- One of a job's files.
SELECT data FROM flatten_job_files WHERE job_id = %(id)s AND name = %(name)s;

-- name: notify
-- Wake the runners listening on flatten_jobs (delivered when the transaction commits).
SELECT pg_notify('flatten_jobs', %(event)s);
