#!/usr/bin/env python3
"""Independent read of the AV2 sample with pyarrow (not a project dependency; run in any venv with
pyarrow) — the values it prints are hard-coded in crates/logs/tests/av2.rs."""
import glob
import sys

import pyarrow.parquet as pq

root = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/av2"
f = glob.glob(f"{root}/*/scenario_*.parquet")[0]
print("codec", pq.ParquetFile(f).metadata.row_group(0).column(0).compression)
rows = pq.read_table(f).to_pylist()
ids = sorted(set(r["track_id"] for r in rows))
print("tracks", len(ids))
for tid, step in [("138951", 49), ("AV", 0)]:
    print([r for r in rows if r["track_id"] == tid and r["timestep"] == step][0])
print("observed max", max(r["timestep"] for r in rows if r["observed"]))
print("scored", sorted(set(r["track_id"] for r in rows if r["object_category"] == 2)))
