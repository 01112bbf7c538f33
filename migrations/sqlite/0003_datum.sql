-- The datum of every estimate: absolute (anchored on GPS/ADS-B) or relative to an
-- uncalibrated master; a master's held calibration names the run it comes from.
ALTER TABLE estimates ADD COLUMN datum TEXT;
ALTER TABLE estimates ADD COLUMN relative_to TEXT;
ALTER TABLE estimates ADD COLUMN held_from_run INTEGER;

-- Earlier versions stored a master without reference data as "accepted" with every
-- parameter 0 ± 0: it was never measured.
UPDATE runs SET accepted = accepted - (
    SELECT COUNT(*) FROM estimates e
    WHERE e.run_id = runs.id AND e.status = 'accepted' AND e.reference_radar IS NULL
);
UPDATE estimates SET status = 'uncalibrated'
    WHERE status = 'accepted' AND reference_radar IS NULL;

-- Values exist only for the parameters an estimate lists; nothing was solved for these.
DELETE FROM estimate_parameters WHERE estimate_id IN (
    SELECT id FROM estimates WHERE status IN ('insufficient_data', 'uncalibrated')
);
DELETE FROM estimate_covariance WHERE estimate_id IN (
    SELECT id FROM estimates WHERE status IN ('insufficient_data', 'uncalibrated')
);

-- A solved estimate was absolute when its run calibrated the master on reference data.
UPDATE estimates SET datum = CASE
    WHEN EXISTS (
        SELECT 1 FROM estimates m
        WHERE m.run_id = estimates.run_id AND m.reference_radar = 'reference'
            AND m.status = 'accepted'
    ) THEN 'absolute'
    ELSE 'relative'
END
WHERE status IN ('accepted', 'ill_conditioned', 'inconsistent');
UPDATE estimates SET relative_to = (
    SELECT m.radar FROM estimates m
    WHERE m.run_id = estimates.run_id
        AND (m.status = 'uncalibrated' OR m.reference_radar = 'reference')
    ORDER BY m.id LIMIT 1
)
WHERE datum = 'relative';
