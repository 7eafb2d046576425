-- Live service instances: each writes `seen_at` every lease round, so the others know how many
-- share the fleet and take only their fair part of the robots' leases.
CREATE TABLE instances (
    name    TEXT    PRIMARY KEY,
    seen_at BIGINT  NOT NULL
);
-- The robot as its lease holder last saw it (JSON), shown by the instances that do not drive it.
ALTER TABLE robot_leases ADD COLUMN status TEXT;
