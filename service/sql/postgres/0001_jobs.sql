-- 0001: the job records and their files (input, result, encoded formats) in PostgreSQL.
-- Times are Unix seconds of the database's clock (flatten_now), so the leases of
-- replicas on several hosts are judged by one clock.
CREATE FUNCTION flatten_now() RETURNS double precision
    LANGUAGE sql STABLE AS $$ SELECT extract(epoch FROM now())::double precision $$;

CREATE TABLE flatten_jobs (
    id text PRIMARY KEY,
    status text NOT NULL
        CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    -- the database refuses a second job under one (client-scoped) Idempotency-Key
    idempotency_key text UNIQUE,
    request_digest text,
    params jsonb NOT NULL,
    created_at double precision NOT NULL,
    started_at double precision,
    finished_at double precision,
    expires_at double precision,
    lease_until double precision,
    owner text,
    attempts integer NOT NULL DEFAULT 0,
    progress double precision,
    stage text,
    error jsonb,
    cancel_requested boolean NOT NULL DEFAULT false,
    client text
);
CREATE INDEX flatten_jobs_queued ON flatten_jobs (created_at) WHERE status = 'queued';
CREATE INDEX flatten_jobs_active ON flatten_jobs (client, status)
    WHERE status IN ('queued', 'running');
CREATE INDEX flatten_jobs_expiry ON flatten_jobs (expires_at) WHERE expires_at IS NOT NULL;

-- A job's files go with its record: deleting or expiring the record deletes them.
CREATE TABLE flatten_job_files (
    job_id text NOT NULL REFERENCES flatten_jobs (id) ON DELETE CASCADE,
    name text NOT NULL,
    data bytea NOT NULL,
    PRIMARY KEY (job_id, name)
);
