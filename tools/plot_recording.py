"""What the live view's panels show, drawn from a companion MCAP: map (zones, plans, track) and replan latency.

    python -m tools.plot_recording out/demo_flight.mcap -o docs/figures/live_panels.png

It reads only the JSON channels a Foxglove layout would use (``/airspace/geojson``,
``/planner/path_geojson``, ``/vehicle/fix``, ``/planner/replan``), so the figure is
what a viewer of the live view or of the file sees. Longitude/latitude are drawn
in metres east/north of the first fix (a local equirectangular view).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def read_channels(path: Path) -> dict[str, list]:
    """``topic → [(log_time ns, decoded JSON)]`` of the channels drawn (a truncated file: what is there)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    want = ("/airspace/geojson", "/planner/path_geojson", "/vehicle/fix", "/planner/replan")
    out: dict[str, list] = {t: [] for t in want}
    with open(path, "rb") as f:
        try:
            for _, ch, m in NonSeekingReader(f).iter_messages(topics=list(want), log_time_order=False):
                out[ch.topic].append((m.log_time, json.loads(m.data)))
        except (McapError, ValueError):
            pass
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mcap", type=Path, help="a companion MCAP (recorder, demo or replay)")
    ap.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    a = ap.parse_args(argv)
    try:
        ch = read_channels(a.mcap)
    except OSError as e:
        print(f"plot_recording: cannot read {a.mcap}: {e}", file=sys.stderr)
        return 2
    fixes = ch["/vehicle/fix"]
    if not fixes:
        print(f"plot_recording: {a.mcap} has no /vehicle/fix messages: not a companion flight", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lat0, lon0 = fixes[0][1]["latitude"], fixes[0][1]["longitude"]
    kx, ky = 111_320.0 * math.cos(math.radians(lat0)), 110_540.0

    def xy(coords):
        return [(lo - lon0) * kx for lo, la in coords], [(la - lat0) * ky for lo, la in coords]

    fig, (ax, al) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.6, 1]})
    for _, msg in ch["/airspace/geojson"][:1]:
        for feat in json.loads(msg["geojson"])["features"]:
            g = feat["geometry"]
            polys = [g["coordinates"]] if g["type"] == "Polygon" else g["coordinates"] if g["type"] == "MultiPolygon" else []
            for poly in polys:
                x, y = xy(poly[0])
                if feat.get("properties", {}).get("role") == "domain":
                    ax.plot(x, y, color="k", lw=1)
                else:
                    ax.fill(x, y, color="0.65")
    plans = ch["/planner/path_geojson"]
    for k, (_, msg) in enumerate(plans):
        line = json.loads(msg["geojson"])["features"][0]["geometry"]["coordinates"]
        x, y = xy(line)
        ax.plot(x, y, color="tab:blue", lw=2.0 if k == 0 else 0.6, alpha=1.0 if k == 0 else 0.35,
                ls="--" if k == 0 else "-", label="first plan" if k == 0 else ("later plans" if k == 1 else None))
    x, y = xy([(f["longitude"], f["latitude"]) for _, f in fixes])
    ax.plot(x, y, color="tab:red", lw=1.8, label="vehicle (/vehicle/fix)")
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title("Map panel: zones, plans, track")
    ax.legend(loc="lower right", fontsize=8)
    reps = ch["/planner/replan"]
    if reps:
        t0 = fixes[0][0]
        al.plot([(t - t0) * 1e-9 for t, _ in reps], [r["latency_ms"] for _, r in reps], ".", color="tab:blue")
    al.set_xlabel("flight time [s]")
    al.set_ylabel("replan latency [ms]")
    al.set_title(f"Plot panel: /planner/replan.latency_ms ({len(reps)} replans)")
    al.grid(alpha=0.3)
    fig.tight_layout()
    a.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.output, dpi=110)
    print(f"wrote {a.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
