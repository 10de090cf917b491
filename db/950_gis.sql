-- The catalogue as GIS layers (schema gis: migration 0014). Every geometry is typed and in
-- EPSG:4326 (typmod casts), so geometry_columns lists one type and SRID per layer whatever
-- the collections' UTM zones, and QGIS, GDAL and the OGC API server (geolocate ogc) show
-- them as layers. Each view has an integer `id`, unique in it: the feature id.
-- These views are the one way a cell or an image becomes a map feature (`cells export`
-- reads gis.cells). No file paths: the role geolocate_reader, which may read these views
-- and nothing else, is meant for people who should not learn the data folder's layout.
-- Only views, functions that read no table and PostGIS's own functions are used here: a
-- function that reads a table runs with the rights of whoever selects from the view.
-- Idempotent: re-applied whenever a migration run reaches head.

-- The read-only role. Roles belong to the cluster, not to this database: another catalogue
-- on the same server (or a database cloned from a template) may have made it already.
DO $$
BEGIN
    IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'geolocate_reader') THEN
        IF NOT EXISTS (SELECT FROM pg_roles
                       WHERE rolname = current_user AND (rolsuper OR rolcreaterole)) THEN
            RAISE WARNING 'role geolocate_reader is missing and % may not create roles: '
                'ask an administrator to run CREATE ROLE geolocate_reader NOLOGIN, then run '
                'geolocate db upgrade', current_user;
            RETURN;
        END IF;
        CREATE ROLE geolocate_reader NOLOGIN;
    END IF;
EXCEPTION
    -- another database of the cluster created it in the same moment
    WHEN duplicate_object OR unique_violation THEN NULL;
END
$$;

DROP VIEW IF EXISTS gis.coverage;
DROP VIEW IF EXISTS gis.plan_points;
DROP VIEW IF EXISTS gis.query_results;
DROP VIEW IF EXISTS gis.cell_membership;
DROP VIEW IF EXISTS gis.cells;
DROP VIEW IF EXISTS gis.images;

-- One point per image.
CREATE VIEW gis.images AS
SELECT
    i.id,
    c.name                                           AS collection,
    i.collection_id,
    i.status,
    i.heading_deg,
    i.width,
    i.height,
    i.altitude_m,
    i.n_features,
    i.shard_id,
    i.created_at                                     AS ingested_at,
    i.geom_wgs84::geometry(Point, 4326)              AS geom
FROM images i
JOIN collections c ON c.id = i.collection_id;
COMMENT ON VIEW gis.images IS
    'one point per image (WGS84); status: registered (position only), ready (features in '
    'shard shard_id) or failed';

-- One polygon per cell of each collection's current set: the circle drawn in the
-- collection's metric SRID (so it is a circle on the ground), in lon/lat, exterior ring
-- counter-clockwise as RFC 7946 wants. The current set: the same rule as
-- current_cell_set(), spelled out (that function reads cell_sets with the reader's rights).
CREATE VIEW gis.cells AS
SELECT
    cl.id,
    c.name                                           AS collection,
    cl.collection_id,
    s.id                                             AS set_id,
    s.version                                        AS set_version,
    cl.scheme,
    cl.depth,
    cl.orientation,
    cl.radius_m,
    c.srid,
    ST_X(cl.centre)                                  AS x,
    ST_Y(cl.centre)                                  AS y,
    ST_Y(ST_Transform(cl.centre, 4326))              AS lat,
    ST_X(ST_Transform(cl.centre, 4326))              AS lon,
    cl.n_images,
    cl.n_features,
    cl.over_limit,
    cell_index_status(ml.image_ids, ix.members_sha256) AS index_status,
    ix.backend                                        AS index_backend,
    (SELECT sum((f.value ->> 'bytes')::bigint)
     FROM jsonb_each(ix.manifest -> 'files') f)       AS index_bytes,
    ix.built_at                                       AS index_built_at,
    cl.created_at,
    ST_ForcePolygonCCW(ST_Transform(cl.circle, 4326))::geometry(Polygon, 4326) AS geom
FROM collections c
CROSS JOIN LATERAL (
    SELECT id, version FROM cell_sets
    WHERE collection_id = c.id AND purpose = 'serving'
    ORDER BY version DESC LIMIT 1
) s
JOIN cell_set_cells sc ON sc.set_id = s.id
JOIN cells cl ON cl.id = sc.cell_id
LEFT JOIN cell_member_lists ml ON ml.cell_id = cl.id
LEFT JOIN cell_indexes ix ON ix.cell_id = cl.id;
COMMENT ON VIEW gis.cells IS
    'one polygon (WGS84) per cell of the current set of each collection; x, y: the centre '
    'in the collection''s SRID; index_status: built, stale or missing; index_bytes: its files';

-- One point per (cell, image) of the current sets: the images of a cell, at the image.
CREATE VIEW gis.cell_membership AS
SELECT
    (cl.id::bigint << 32) | u.image_id               AS id,
    cl.id                                            AS cell_id,
    u.image_id,
    c.name                                           AS collection,
    s.version                                        AS set_version,
    i.geom_wgs84::geometry(Point, 4326)              AS geom
FROM collections c
CROSS JOIN LATERAL (
    SELECT id, version FROM cell_sets
    WHERE collection_id = c.id AND purpose = 'serving'
    ORDER BY version DESC LIMIT 1
) s
JOIN cell_set_cells sc ON sc.set_id = s.id
JOIN cells cl ON cl.id = sc.cell_id
JOIN cell_member_lists ml ON ml.cell_id = cl.id
CROSS JOIN LATERAL unnest(ml.image_ids) AS u(image_id)
JOIN images i ON i.id = u.image_id;
COMMENT ON VIEW gis.cell_membership IS
    'one point (WGS84) per image of each cell of the current sets; id: cell_id << 32 | image_id';

-- One line per evaluated query, from its true position to the estimate (NULL geometry
-- when it gave none): the map of where an evaluation went wrong.
CREATE VIEW gis.query_results AS
SELECT
    (q.run_id::bigint << 32) | q.ordinal             AS id,
    q.run_id,
    r.label                                          AS run_label,
    c.name                                           AS collection,
    q.ordinal,
    q.error_m,
    (r.params ->> 'within_m')::double precision      AS within_m,
    (SELECT min((h ->> 'rank')::integer) FROM jsonb_array_elements(q.results) h
     WHERE (h ->> 'distance_m')::double precision
           <= (r.params ->> 'within_m')::double precision) AS right_rank,
    q.known,
    q.confidence,
    q.matches_known,
    q.n_cells,
    q.seconds,
    q.error,
    r.created_at                                     AS run_at,
    ST_MakeLine(ST_SetSRID(ST_MakePoint(q.truth_lon, q.truth_lat), 4326),
                ST_SetSRID(ST_MakePoint(q.est_lon, q.est_lat), 4326))::geometry(LineString, 4326)
                                                     AS geom
FROM evaluation_queries q
JOIN evaluation_runs r ON r.id = q.run_id
JOIN collections c ON c.id = r.collection_id;
COMMENT ON VIEW gis.query_results IS
    'one line (WGS84) per evaluated query from its truth to its estimate; right_rank: rank '
    'of the first result within within_m of the truth (NULL: none); id: run_id << 32 | ordinal';

-- One point per point of each capture plan (`geolocate plan`): where to photograph.
CREATE VIEW gis.plan_points AS
SELECT
    pt.id,
    p.name                                           AS plan,
    pt.plan_id,
    pt.source                                        AS sampling,
    pt.ordinal,
    (p.params ->> 'headings')::integer               AS headings,
    (p.params ->> 'fov_deg')::double precision       AS fov_deg,
    pt.geom_wgs84::geometry(Point, 4326)             AS geom
FROM plan_points pt
JOIN capture_plans p ON p.id = pt.plan_id;
COMMENT ON VIEW gis.plan_points IS
    'one point (WGS84) per capture plan point; sampling: road or grid (plan_points.source); '
    'headings views each';

-- One polygon per gap of each collection's latest coverage (`geolocate coverage`): where
-- no database photo lies within within_m.
CREATE VIEW gis.coverage AS
SELECT
    g.id,
    c.name                                           AS collection,
    g.collection_id,
    p.name                                           AS plan,
    g.within_m,
    g.rank,
    g.area_m2,
    g.measured_at,
    g.geom_wgs84::geometry(Polygon, 4326)            AS geom
FROM coverage_gaps g
JOIN collections c ON c.id = g.collection_id
LEFT JOIN capture_plans p ON p.id = g.plan_id;
COMMENT ON VIEW gis.coverage IS
    'one polygon (WGS84) per uncovered gap of each collection''s latest coverage: no '
    'database photo within within_m; rank 1: the largest';

-- The reader sees these layers and nothing else (views read the tables with their owner's
-- rights). Granted again on every apply: dropping a view drops its grants.
DO $$
BEGIN
    IF EXISTS (SELECT FROM pg_roles WHERE rolname = 'geolocate_reader') THEN
        GRANT USAGE ON SCHEMA gis TO geolocate_reader;
        GRANT SELECT ON gis.images, gis.cells, gis.cell_membership, gis.query_results,
            gis.plan_points, gis.coverage
            TO geolocate_reader;
    END IF;
END
$$;
