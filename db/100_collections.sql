-- Collections: a region of interest with one metric SRID for all its planar geometry.
-- Idempotent: re-applied whenever a migration run reaches head.

-- UTM zone (WGS84) of a point: 326zz north of the equator, 327zz south.
CREATE OR REPLACE FUNCTION utm_srid(pt geometry) RETURNS integer
LANGUAGE sql IMMUTABLE STRICT PARALLEL SAFE AS $$
    SELECT (CASE WHEN ST_Y(ST_Transform(pt, 4326)) >= 0 THEN 32600 ELSE 32700 END)
           + LEAST(60, GREATEST(1, floor((ST_X(ST_Transform(pt, 4326)) + 180) / 6)::integer + 1))
$$;
COMMENT ON FUNCTION utm_srid(geometry) IS 'SRID of the WGS84 UTM zone that contains the point';

-- A collection's SRID must be a projected system measured in metres: cell radii and
-- distances are planar metres in it.
CREATE OR REPLACE FUNCTION collections_check_srid() RETURNS trigger
LANGUAGE plpgsql AS $$
DECLARE
    proj text;
BEGIN
    SELECT proj4text INTO proj FROM spatial_ref_sys WHERE srid = NEW.srid;
    IF NOT FOUND THEN
        RAISE EXCEPTION 'SRID % is not in spatial_ref_sys', NEW.srid
            USING ERRCODE = 'check_violation', HINT = 'use a metric projected SRID, e.g. a UTM zone';
    END IF;
    IF proj NOT LIKE '%+units=m%' THEN
        RAISE EXCEPTION 'SRID % is not a projected system in metres', NEW.srid
            USING ERRCODE = 'check_violation', HINT = 'use a metric projected SRID, e.g. a UTM zone';
    END IF;
    RETURN NEW;
END
$$;

CREATE OR REPLACE TRIGGER collections_check_srid
    BEFORE INSERT OR UPDATE OF srid ON collections
    FOR EACH ROW EXECUTE FUNCTION collections_check_srid();
