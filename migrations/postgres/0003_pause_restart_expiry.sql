-- Pause, restart from a stroke, and artifact expiry.
-- The stroke a drawing starts with: 0, or the one an operator restarted it from (the strokes
-- before it are already on the sheet of the robot that drew them).
ALTER TABLE jobs ADD COLUMN first_stroke BIGINT NOT NULL DEFAULT 0;
-- While a drawing is paused (the arm holds with the pen up): since when. NULL otherwise.
ALTER TABLE jobs ADD COLUMN paused_at BIGINT;
-- When the expiry sweep deleted the job's sketch, plan and drawing. NULL while they are kept.
ALTER TABLE jobs ADD COLUMN artifacts_expired_at BIGINT;
