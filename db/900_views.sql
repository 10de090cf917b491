-- Views people query by hand. Dropped and recreated so a changed column list applies.

DROP VIEW IF EXISTS collection_stats;
CREATE VIEW collection_stats AS
SELECT
    c.id                                                   AS collection_id,
    c.name,
    c.srid,
    c.upright,
    count(i.id)                                            AS n_images,
    count(i.id) FILTER (WHERE i.status = 'registered')     AS n_registered,
    count(i.id) FILTER (WHERE i.status = 'ready')          AS n_ready,
    count(i.id) FILTER (WHERE i.status = 'failed')         AS n_failed,
    coalesce(sum(i.n_features), 0)                         AS n_features,
    (SELECT count(*) FROM ingest_failures f WHERE f.collection_id = c.id) AS n_ingest_failures,
    ST_SetSRID(ST_Extent(i.geom_wgs84)::geometry, 4326)    AS extent_wgs84,
    c.created_at
FROM collections c
LEFT JOIN images i ON i.collection_id = c.id
GROUP BY c.id;
COMMENT ON VIEW collection_stats IS
    'one row per collection: image counts by status, features, ingest failures, extent; '
    'upright: whether the rotation filter is absolute (false: relative to each image pair)';
