-- The job store's queries on SQLite (service.jobs.JobStore). Each query is named by the
-- "-- name: <name>" line above it; the same names in postgres.sql do the same on
-- PostgreSQL, so service.jobs.JobStoreBase holds the logic once. Parameters are :named;
-- a list (:ids) is passed as a JSON array. Times are Unix seconds from the caller's clock.

-- name: get_job
-- One job by id.
SELECT * FROM jobs WHERE id = :id;

-- name: find_by_key
-- The job made under an (already client-scoped) Idempotency-Key.
SELECT * FROM jobs WHERE idempotency_key = :key;

-- name: insert_job
-- A new queued job; a used key is refused by the UNIQUE constraint (IntegrityError).
INSERT INTO jobs (id, status, idempotency_key, request_digest, params, created_at, client)
VALUES (:id, 'queued', :key, :digest, :params, :now, :client)
RETURNING *;

-- name: claim_job
-- Lease the next queued job: from the client with the fewest running jobs, then the
-- oldest (SQLite has one writer at a time, so no two stores take the same job).
UPDATE jobs SET status = 'running', started_at = :now, owner = :owner,
       lease_until = :now + :lease_s, attempts = attempts + 1
WHERE id = (SELECT q.id FROM jobs AS q WHERE q.status = 'queued'
            ORDER BY (SELECT COUNT(*) FROM jobs AS r
                      WHERE r.status = 'running' AND r.client IS q.client),
                     q.created_at, q.id
            LIMIT 1)
  AND status = 'queued'
RETURNING *;

-- name: renew_leases
-- Extend the leases of this store's running jobs.
UPDATE jobs SET lease_until = :now + :lease_s
WHERE owner = :owner AND status = 'running' AND id IN (SELECT value FROM json_each(:ids));

-- name: set_progress
-- This store's running job's fraction done and stage.
UPDATE jobs SET progress = :progress, stage = :stage
WHERE id = :id AND status = 'running' AND owner = :owner;

-- name: finish_job
-- A queued job, or this store's running one, ends (succeeded, failed or cancelled) and
-- starts to expire. A job another store has taken since (this one's lease ran out) is
-- not this store's to end: no row.
UPDATE jobs SET status = :status, finished_at = :now, expires_at = :now + :ttl_s,
       error = :error, lease_until = NULL,
       progress = CASE WHEN :status = 'succeeded' THEN 1.0 ELSE progress END
WHERE id = :id AND (status = 'queued' OR (status = 'running' AND owner = :owner))
RETURNING *;

-- name: cancel_job
-- A queued job is cancelled at once; a running one is flagged for its runner.
UPDATE jobs SET
    status = CASE WHEN status = 'queued' THEN 'cancelled' ELSE status END,
    finished_at = CASE WHEN status = 'queued' THEN :now ELSE finished_at END,
    expires_at = CASE WHEN status = 'queued' THEN :now + :ttl_s ELSE expires_at END,
    cancel_requested = CASE WHEN status = 'running' THEN 1 ELSE cancel_requested END
WHERE id = :id
RETURNING *;

-- name: delete_finished
-- Remove a finished job's record.
DELETE FROM jobs WHERE id = :id AND status IN ('succeeded', 'failed', 'cancelled')
RETURNING id;

-- name: release_job
-- Put this store's running job back in the queue; :uncount 1 takes its claim back.
UPDATE jobs SET status = 'queued', owner = NULL, lease_until = NULL, progress = NULL,
       attempts = attempts - :uncount
WHERE id = :id AND status = 'running' AND owner = :owner
RETURNING *;

-- name: cancel_requested
-- Those of :ids that run and whose cancellation was asked for.
SELECT id FROM jobs WHERE cancel_requested = 1 AND status = 'running'
  AND id IN (SELECT value FROM json_each(:ids));

-- name: requeue_orphans
-- Other stores' running jobs whose lease ran out (their service died) go back to the
-- queue; this store's own are its runner's to release.
UPDATE jobs SET status = 'queued', owner = NULL, lease_until = NULL, progress = NULL
WHERE status = 'running' AND lease_until < :now AND owner IS NOT :owner
RETURNING id;

-- name: expire_jobs
-- Delete finished jobs past their expiry.
DELETE FROM jobs WHERE expires_at IS NOT NULL AND expires_at < :now RETURNING id;

-- name: count_by_status
-- Jobs by status (for /metrics).
SELECT status, COUNT(*) AS n FROM jobs GROUP BY status;

-- name: active_count
-- Queued and running jobs of one client (of every client when :client is NULL).
SELECT COUNT(*) AS n FROM jobs
WHERE status IN ('queued', 'running') AND (:client IS NULL OR client = :client);
