"""The catalogue layer: the one place that asks PostgreSQL what every stage asks.

- :mod:`.collections` — a collection by name (one error, one exit code), its feature
  parameters, creating one on first ingest;
- :mod:`.cellsets` — the current or a named cell set, its cells, and the cells a prior
  selects through the SQL function ``cells_for_prior`` (db/200_cells.sql);
- :mod:`.images` — where database images are (positions, paths), for the query;
- :mod:`.locks` — the advisory locks that keep concurrent jobs apart, one style;
- :mod:`.runs` — evaluation runs and their queries.

SQL here is written one way: psycopg named parameters (``%(name)s``) through
:func:`.sql.rows` and friends, on a SQLAlchemy connection or the psycopg one under it
(same transaction), so stages that drive a raw connection (the cell splitter) and those
that hold an ORM-level one ask the same functions.
"""
