-- Client isolation. `client` is the owner of a job: `key:<sha-256 prefix of the API key>`,
-- `admin`, or `public` when keys are off (jobs from before this migration keep their
-- `key<N>` owner, which only the admin reaches). Each job remembers the SHA-256 of the upload
-- its idempotency key came with, so the same key with a different photo is a conflict.
ALTER TABLE jobs ADD COLUMN upload_sha256 TEXT;
-- A client's own listing, newest first.
CREATE INDEX jobs_client_seq ON jobs (client, seq);
