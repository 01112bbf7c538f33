-- The leadership lease's expiry, in the database's clock: a leader renews it every
-- heartbeat; another instance takes the lease (and the next epoch) only once it passed.
-- NULL: no live lease (a database from before leases, or a leader that stopped).
ALTER TABLE cluster_leader ADD COLUMN lease_expires_at TIMESTAMPTZ;
