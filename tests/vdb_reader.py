"""Run with the SYSTEM python3 (Debian's python3-openvdb, OpenVDB's own bindings): reads a .vdb
and prints JSON. No slicemap code; the test compares the answers with the slicemap.

    /usr/bin/python3 tests/vdb_reader.py FILE '{"probe": [[i, j, k], ...]}'

prints, per grid: name, class, type, background, active voxel count, the index-to-world
images of the probes' indices, and for each probe (value, active)."""
import json
import sys

import pyopenvdb as vdb

path, request = sys.argv[1], json.loads(sys.argv[2])
out = []
for grid in vdb.readAll(path)[0]:
    access = grid.getConstAccessor()
    probes = [tuple(p) for p in request.get("probe", [])]
    out.append({
        "name": grid.name,
        "class": grid.gridClass,
        "type": grid.valueTypeName,
        "background": grid.background,
        "active": grid.activeVoxelCount(),
        "world": [list(grid.transform.indexToWorld(p)) for p in probes],
        "values": [list(access.probeValue(p)) for p in probes],
        "metadata": {k: str(v) for k, v in grid.metadata.items()},
    })
print(json.dumps(out))
