"""Scale out: one executor interface (local pool or Dask), worker-side index caches, and the
three placements of features — cells, IKdt and DKdt (Aly, Munich and Perona).

Modules: ``executor`` (the interface, the local engine), ``dask_engine`` (the Dask engine),
``worker`` (the WorkerPlugin and per-worker index cache; the ``--preload`` module),
``site`` (what a worker must see), ``placement`` (rendezvous hashing of cells),
``toptree`` (the DKdt top tree), ``search`` (budgets, per-partition search, merging),
``partitions`` (catalogue rows), ``build`` (building partition sets), ``tasks`` (the
functions workers run), ``roots`` (the query side: visits, remote search, merging),
``cluster`` (`geolocate cluster start|status|stop`), ``record`` (its cluster.json),
``tls`` (certificates), ``address`` (which schedulers a client may reach, and how).
"""
