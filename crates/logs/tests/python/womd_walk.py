#!/usr/bin/env python3
"""Independent stdlib-only walk of a WOMD Scenario TFRecord (no protobuf library).

Used to read values independently of the Rust importer; the numbers it prints are hard-coded in
crates/logs/tests/womd.rs. Usage: womd_walk.py FILE
"""
import struct
import sys


def varint(b, i):
    r = s = 0
    while True:
        c = b[i]
        i += 1
        r |= (c & 0x7F) << s
        s += 7
        if c < 0x80:
            return r, i


def fields(b):
    i = 0
    while i < len(b):
        key, i = varint(b, i)
        f, wt = key >> 3, key & 7
        if wt == 0:
            v, i = varint(b, i)
        elif wt == 1:
            v = b[i:i + 8]
            i += 8
        elif wt == 5:
            v = b[i:i + 4]
            i += 4
        elif wt == 2:
            n, i = varint(b, i)
            v = b[i:i + n]
            i += n
        else:
            raise ValueError(f"wire type {wt}")
        yield f, wt, v


def main(path):
    data = open(path, "rb").read()
    off = 0
    while off < len(data):
        (n,) = struct.unpack("<Q", data[off:off + 8])
        payload = data[off + 12: off + 12 + n]
        off += 12 + n + 4
        tracks = []
        kinds = {}
        sid = None
        cur = None
        sdc = None
        ts = []
        ttp = []
        lane_ids = []
        for f, wt, v in fields(payload):
            if f == 5:
                sid = v.decode()
            elif f == 10:
                cur = v
            elif f == 6:
                sdc = v
            elif f == 1:
                if wt == 2:
                    ts += [x[0] for x in struct.iter_unpack("<d", v)]
                else:
                    ts.append(struct.unpack("<d", v)[0])
            elif f == 11:
                ttp.append(dict((ff, vv) for ff, _, vv in fields(v)).get(1, 0))
            elif f == 2:
                tr = {"states": []}
                for ff, wwt, vv in fields(v):
                    if ff == 1:
                        tr["id"] = vv
                    elif ff == 2:
                        tr["type"] = vv
                    elif ff == 3:
                        st = {}
                        for f3, w3, v3 in fields(vv):
                            if w3 == 1:
                                st[f3] = struct.unpack("<d", v3)[0]
                            elif w3 == 5:
                                st[f3] = struct.unpack("<f", v3)[0]
                            else:
                                st[f3] = v3
                            st.setdefault("wt", {})[f3] = w3
                        tr["states"].append(st)
                tracks.append(tr)
            elif f == 8:
                fid = None
                for ff, wwt, vv in fields(v):
                    if ff == 1:
                        fid = vv
                    else:
                        kinds[ff] = kinds.get(ff, 0) + 1
                        if ff == 3:
                            lane_ids.append(fid)
        print("scenario", sid, "current", cur, "sdc_index", sdc, "n_ts", len(ts), "ts0", ts[0], "ts1", ts[1])
        print("tracks", len(tracks), "types", {t: sum(1 for x in tracks if x.get("type") == t) for t in range(5)})
        print("map feature kinds", kinds)
        print("tracks_to_predict idx", ttp, "ids", [tracks[i]["id"] for i in ttp])
        print("sdc id", tracks[sdc]["id"])
        t0 = tracks[0]
        s = t0["states"][cur]
        print("track0 id", t0["id"], "type", t0.get("type"), "state[cur] wire types", s.get("wt"))
        print("  cx %.17g cy %.17g len %.9g wid %.9g head %.9g vx %.9g vy %.9g valid %s" % (
            s.get(2), s.get(3), s.get(5), s.get(6), s.get(8), s.get(9), s.get(10), s.get(11)))
        sd = tracks[sdc]["states"][cur]
        print("sdc state[cur] cx %.17g cy %.17g head %.9g" % (sd.get(2), sd.get(3), sd.get(8)))
        nvalid = sum(1 for t in tracks for st in t["states"] if st.get(11) == 1)
        print("valid states", nvalid, "of", sum(len(t["states"]) for t in tracks))


if __name__ == "__main__":
    main(sys.argv[1])
