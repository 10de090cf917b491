-- Capture plans (`geolocate plan`, migration 0015): the view people query by hand.
-- Idempotent: re-applied whenever a migration run reaches head.

DROP VIEW IF EXISTS plan_stats;
CREATE VIEW plan_stats AS
SELECT
    p.id                                                   AS plan_id,
    p.name,
    p.srid,
    count(pt.id) FILTER (WHERE pt.source = 'road')         AS n_road_points,
    count(pt.id) FILTER (WHERE pt.source = 'grid')         AS n_grid_points,
    count(pt.id) * coalesce((p.params ->> 'headings')::integer, 1) AS n_views,
    (p.params #>> '{road,spacing_m}')::double precision    AS road_spacing_m,
    (p.params #>> '{grid,spacing_m}')::double precision    AS grid_spacing_m,
    ST_SetSRID(ST_Extent(pt.geom_wgs84)::geometry, 4326)   AS extent_wgs84,
    p.created_at
FROM capture_plans p
LEFT JOIN plan_points pt ON pt.plan_id = p.id
GROUP BY p.id;
COMMENT ON VIEW plan_stats IS
    'one row per capture plan: points along roads and on the grid, views (points x '
    'headings), spacings, extent';
