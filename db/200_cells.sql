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

-- Whether a cell's index is built from its current members: 'missing' (no index row:
-- built_sha256 NULL), 'stale' (members changed since) or 'built'. Reads no table, so a
-- view using it serves a role that may read only the view (gis.cells).
CREATE OR REPLACE FUNCTION cell_index_status(members integer[], built_sha256 text)
RETURNS text
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT CASE
        WHEN built_sha256 IS NULL THEN 'missing'
        -- same digest as geolocate.index.build.members_sha256 (ids ascending, comma-joined)
        WHEN built_sha256 <> encode(sha256(convert_to(
                 array_to_string(members, ','), 'UTF8')), 'hex') THEN 'stale'
        ELSE 'built'
    END
$$;
COMMENT ON FUNCTION cell_index_status(integer[], text) IS
    'missing, stale or built: a cell index (members_sha256, NULL if none) against its members';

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
    cell_index_status(ml.image_ids, x.members_sha256) AS index_status,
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

-- A WGS84 prior in a metric SRID, clipped first to the surroundings of `area` (a WGS84
-- geometry: what it will be tested against). A prior far larger than a collection (a
-- whole-world box) degenerates in the transform to the collection's UTM zone; the clip keeps
-- every point within `reach_m` of the area (with 10% and 1 km to spare: degrees taken short,
-- UTM's scale), so no distance test up to reach_m changes. A prior inside it is kept as is.
CREATE OR REPLACE FUNCTION prior_in_srid(
    prior geometry, area geometry, reach_m double precision, srid integer
) RETURNS geometry
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    WITH m AS (
        SELECT (reach_m * 1.1 + 1000.0) / 110000.0 AS dlat,
               ST_XMin(area) AS w, ST_YMin(area) AS s, ST_XMax(area) AS e, ST_YMax(area) AS n
    ), b AS (
        SELECT ST_MakeEnvelope(
                   greatest(-180, w - dlon), greatest(-90, s - dlat),
                   least(180, e + dlon), least(90, n + dlat), 4326) AS box
        FROM m CROSS JOIN LATERAL (
            SELECT dlat / cos(radians(least(89.0, greatest(abs(s), abs(n)) + dlat))) AS dlon
        ) l
    )
    SELECT ST_Transform(
               CASE WHEN ST_CoveredBy(prior, b.box) THEN prior
                    ELSE ST_Intersection(prior, b.box) END, srid)
    FROM b
$$;
COMMENT ON FUNCTION prior_in_srid(geometry, geometry, double precision, integer) IS
    'a WGS84 prior transformed to a metric SRID after clipping it to reach_m around area '
    '(a whole-world prior does not degenerate in a UTM zone)';

-- Cells whose circles intersect a prior region (WGS84; SRID 0 is read as WGS84), of each
-- collection's current set, or of one given set (`cell_set`, any purpose: baseline sets of
-- `evaluate --schemes` too). Exact for circles: the prior is transformed into the
-- collection's SRID and a cell matches when its centre lies within radius_m + within_m of
-- it; `within_m` lets a circle prior stay a point and a radius (geolocate's query does so).
-- The prior is clipped to the set's cells first (prior_in_srid): however large, it meets
-- every cell it covers.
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
        SELECT CASE WHEN ST_SRID(prior) = 0 THEN ST_SetSRID(prior, 4326)
                    WHEN ST_SRID(prior) = 4326 THEN prior
                    ELSE ST_Transform(prior, 4326) END AS g
    ), sets AS (
        SELECT c.id AS collection_id, c.srid, s.id AS set_id, s.version
        FROM collections c
        JOIN cell_sets s ON s.collection_id = c.id
            AND s.id = coalesce(cell_set, current_cell_set(c.id))
        WHERE (collection_name IS NULL OR c.name = collection_name)
    ), t AS (
        SELECT sets.*, prior_in_srid(p.g, a.area, a.r + within_m, sets.srid) AS g
        FROM sets
        CROSS JOIN p
        CROSS JOIN LATERAL (
            SELECT ST_SetSRID(ST_Extent(ST_Transform(cl.centre, 4326))::geometry, 4326) AS area,
                   max(cl.radius_m) AS r
            FROM cell_set_cells sc JOIN cells cl ON cl.id = sc.cell_id
            WHERE sc.set_id = sets.set_id
        ) a
    )
    SELECT cl.id, t.collection_id, t.version, cl.radius_m, cl.n_images,
           ST_Distance(cl.centre, t.g)
    FROM t
    JOIN cell_set_cells sc ON sc.set_id = t.set_id
    JOIN cells cl ON cl.id = sc.cell_id
    WHERE
      -- index prefilter: the circle polygon's box (its vertices include the four extreme
      -- points of the circle) widened by within_m and a metre against rounding; then the
      -- exact test
      cl.circle && ST_Expand(t.g, within_m + 1.0)
      AND ST_DWithin(cl.centre, t.g, cl.radius_m + within_m)
    ORDER BY t.collection_id, cl.id
$$;
COMMENT ON FUNCTION cells_for_prior(geometry, text, double precision, integer) IS
    'cells of the current set(s), or of one given set, intersecting a WGS84 prior geometry '
    '(exact for circles; within_m widens the prior, e.g. by a circle prior''s radius)';
