-- Cells: the SQL interface to cell sets (tables: migration 0003).
-- Idempotent: re-applied whenever a migration run reaches head. Views are dropped and
-- recreated so a changed column list applies; dependants first.

DROP VIEW IF EXISTS cell_stats;
DROP VIEW IF EXISTS cell_set_stats;
DROP VIEW IF EXISTS cell_members;

-- The current cell set of a collection: its highest committed serving version (baseline
-- sets, built by `evaluate --schemes`, are never current).
CREATE OR REPLACE FUNCTION current_cell_set(collection integer) RETURNS integer
LANGUAGE sql STABLE STRICT PARALLEL SAFE AS $$
    SELECT id FROM cell_sets
    WHERE collection_id = collection AND purpose = 'serving'
    ORDER BY version DESC LIMIT 1
$$;
COMMENT ON FUNCTION current_cell_set(integer) IS
    'id of the current (highest serving version) cell set of a collection; NULL if none';

-- One row per (cell, image): the relational view of cell_member_lists.
CREATE VIEW cell_members AS
SELECT m.cell_id, u.image_id
FROM cell_member_lists m
CROSS JOIN LATERAL unnest(m.image_ids) AS u(image_id);
COMMENT ON VIEW cell_members IS 'one row per image of each cell (cell_member_lists unnested)';

-- One row per cell set version.
CREATE VIEW cell_set_stats AS
SELECT
    s.id                                             AS set_id,
    s.collection_id,
    c.name                                           AS collection,
    s.version,
    s.id = current_cell_set(s.collection_id)         AS is_current,
    s.purpose,
    s.scheme,
    s.params,
    s.based_on_id,
    s.n_cells,
    s.n_images,
    s.created_at
FROM cell_sets s
JOIN collections c ON c.id = s.collection_id;
COMMENT ON VIEW cell_set_stats IS 'one row per cell set version; is_current marks the one in use';

-- One row per cell of each collection's current set.
CREATE VIEW cell_stats AS
SELECT
    cl.id                                            AS cell_id,
    cl.collection_id,
    c.name                                           AS collection,
    s.id                                             AS set_id,
    s.version                                        AS set_version,
    cl.scheme,
    cl.depth,
    cl.orientation,
    ST_Y(ST_Transform(cl.centre, 4326))              AS lat,
    ST_X(ST_Transform(cl.centre, 4326))              AS lon,
    cl.radius_m,
    cl.n_images,
    cl.n_features,
    cl.over_limit,
    CASE
        WHEN x.cell_id IS NULL THEN 'missing'
        -- same digest as geolocate.index.build.members_sha256 (ids ascending, comma-joined)
        WHEN x.members_sha256 <> encode(sha256(convert_to(
                 array_to_string(ml.image_ids, ','), 'UTF8')), 'hex') THEN 'stale'
        ELSE 'built'
    END                                              AS index_status,
    cl.centre,
    cl.created_at,
    x.backend                                        AS index_backend
FROM cell_sets s
JOIN collections c ON c.id = s.collection_id
JOIN cell_set_cells sc ON sc.set_id = s.id
JOIN cells cl ON cl.id = sc.cell_id
LEFT JOIN cell_member_lists ml ON ml.cell_id = cl.id
LEFT JOIN cell_indexes x ON x.cell_id = cl.id
WHERE s.id = current_cell_set(s.collection_id);
COMMENT ON VIEW cell_stats IS
    'one row per cell of the current set of each collection; index_status: built, stale '
    '(members changed since the index was built) or missing; index_backend: flann-kdtree or '
    'faiss-ivfsq8';

-- Cells whose circles intersect a prior region (WGS84; SRID 0 is read as WGS84), of each
-- collection's current set, or of one given set (`cell_set`, any purpose: baseline sets of
-- `evaluate --schemes` too). Exact for circles: the prior is transformed into the
-- collection's SRID and a cell matches when its centre lies within radius_m + within_m of
-- it; `within_m` lets a circle prior stay a point and a radius (geolocate's query does so).
DROP FUNCTION IF EXISTS cells_for_prior(geometry, text);
CREATE OR REPLACE FUNCTION cells_for_prior(
    prior geometry,
    collection_name text DEFAULT NULL,
    within_m double precision DEFAULT 0,
    cell_set integer DEFAULT NULL
)
RETURNS TABLE (
    cell_id integer,
    collection_id integer,
    set_version integer,
    radius_m double precision,
    n_images integer,
    distance_m double precision
)
LANGUAGE sql STABLE PARALLEL SAFE AS $$
    WITH p AS (
        SELECT CASE WHEN ST_SRID(prior) = 0 THEN ST_SetSRID(prior, 4326) ELSE prior END AS g
    )
    SELECT cl.id, cl.collection_id, s.version, cl.radius_m, cl.n_images,
           ST_Distance(cl.centre, t.g)
    FROM collections c
    CROSS JOIN p
    CROSS JOIN LATERAL (SELECT ST_Transform(p.g, c.srid) AS g) t
    JOIN cell_sets s ON s.collection_id = c.id
        AND s.id = coalesce(cell_set, current_cell_set(c.id))
    JOIN cell_set_cells sc ON sc.set_id = s.id
    JOIN cells cl ON cl.id = sc.cell_id
    WHERE (collection_name IS NULL OR c.name = collection_name)
      -- index prefilter: the circle polygon's box (its vertices include the four extreme
      -- points of the circle) widened by within_m and a metre against rounding; then the
      -- exact test
      AND cl.circle && ST_Expand(t.g, within_m + 1.0)
      AND ST_DWithin(cl.centre, t.g, cl.radius_m + within_m)
    ORDER BY cl.collection_id, cl.id
$$;
COMMENT ON FUNCTION cells_for_prior(geometry, text, double precision, integer) IS
    'cells of the current set(s), or of one given set, intersecting a WGS84 prior geometry '
    '(exact for circles; within_m widens the prior, e.g. by a circle prior''s radius)';
