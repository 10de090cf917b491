-- IKdt/DKdt partition sets (migration 0007), one SELECT away.

DROP VIEW IF EXISTS partition_stats;
CREATE VIEW partition_stats AS
SELECT
    s.id                                                     AS set_id,
    c.name                                                   AS collection,
    coalesce('cell set ' || s.cell_set_id, 'single')         AS source,
    s.placement,
    s.n_partitions                                           AS m,
    s.skip,
    s.split,
    s.status,
    p.partition,
    p.n_features,
    p.n_images,
    round(p.n_features::numeric / nullif(s.n_features, 0), 4) AS share,
    (SELECT coalesce(sum((f.value ->> 'bytes')::bigint), 0)
       FROM jsonb_each(coalesce(p.manifest -> 'files', '{}'::jsonb)) f) AS index_bytes,
    p.path,
    p.data_sha256,
    s.top_tree_sha256,
    p.built_at
FROM partition_sets s
JOIN collections c ON c.id = s.collection_id
LEFT JOIN partitions p ON p.set_id = s.id;
COMMENT ON VIEW partition_stats IS
    'one row per partition of every IKdt/DKdt set: features, share of the set, index bytes';
