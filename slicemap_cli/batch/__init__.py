"""Whole asset libraries: the sources, the results table and the Dask engine of ``slicemap batch``.

``sources.collect`` turns folders, globs and manifests (CSV or JSON lines, with per-row options)
into ``Asset``s with their mirrored output names; ``table`` keeps ``OUT_DIR/manifest.jsonl`` (one
row per asset: input hash, options, grid, voxels, seconds per stage, output, status), decides what
a rerun may skip, and writes ``--table`` CSV (and Parquet when pyarrow imports); ``engine.run``
spreads jobs over a Dask cluster (an embedded ``LocalCluster`` or ``--scheduler ADDRESS``) with
a retry after a worker dies, per-job timeouts and a clean stop on Ctrl-C.

The per-asset work itself (voxelize, write, preview) is the CLI's: ``engine.run`` takes it as a
function, so this package imports nothing of ``cli``. Dask is imported only inside ``engine``.
"""
