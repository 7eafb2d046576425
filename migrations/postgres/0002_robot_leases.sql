-- Who drives each robot. One instance holds a robot's lease at a time: it alone checks the
-- robot's health and sends it drawings, each Draw carrying `fence`, which grows every time
-- the robot changes hands, so the agent refuses a Draw from an instance that lost the lease.
CREATE TABLE robot_leases (
    robot_id    TEXT    PRIMARY KEY,
    owner       TEXT,
    lease_until BIGINT,
    fence       BIGINT  NOT NULL DEFAULT 0
);
