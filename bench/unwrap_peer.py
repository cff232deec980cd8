"""Peer for the unwrap benchmark: xatlas (the reference implementation's unwrapper) on the same
OBJ files, with the same page size and padding. Prints one JSON line per mesh.

Optional dependency: `pip install xatlas numpy`. Usage: python3 unwrap_peer.py SIZE PADDING FILE.obj...
"""
import json
import sys
import time

import numpy as np
import xatlas


def read_obj(path):
    vs, fs = [], []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                vs.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                fs.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    return np.array(vs, dtype=np.float32), np.array(fs, dtype=np.uint32)


def main():
    size, padding = int(sys.argv[1]), int(sys.argv[2])
    for path in sys.argv[3:]:
        v, f = read_obj(path)
        start = time.perf_counter()
        atlas = xatlas.Atlas()
        atlas.add_mesh(v, f)
        pack = xatlas.PackOptions()
        pack.resolution = size
        pack.padding = padding
        atlas.generate(pack_options=pack)
        seconds = time.perf_counter() - start
        print(json.dumps({"file": path, "triangles": len(f), "seconds": seconds,
                          "charts": atlas.chart_count, "utilization": float(np.atleast_1d(atlas.utilization)[0])}), flush=True)


if __name__ == "__main__":
    main()
