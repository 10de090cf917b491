-- Images: the projected point is derived from the WGS84 point in the database, so the two
-- can never disagree, whoever writes the row.

CREATE OR REPLACE FUNCTION images_set_projected_point() RETURNS trigger
LANGUAGE plpgsql AS $$
BEGIN
    NEW.geom := ST_Transform(
        NEW.geom_wgs84,
        (SELECT srid FROM collections WHERE id = NEW.collection_id)
    );
    RETURN NEW;
END
$$;

CREATE OR REPLACE TRIGGER images_set_projected_point
    BEFORE INSERT OR UPDATE OF geom_wgs84, collection_id ON images
    FOR EACH ROW EXECUTE FUNCTION images_set_projected_point();

-- Points stored while the trigger above was missing (`geolocate db check` reports that as
-- drift, and every stage refuses such images): derive them now. A scan of images, run
-- only when the files are (re)applied.
UPDATE images i SET geom = ST_Transform(i.geom_wgs84, c.srid)
FROM collections c
WHERE c.id = i.collection_id AND i.geom IS NULL;
