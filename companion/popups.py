"""Pop-up no-fly zones from a watched folder (a temporary restriction arriving in flight).

Every airspace file in the folder (GeoJSON, a QGroundControl .plan fence, … whatever
:func:`cpgplan.airspace.readers.read_zones` reads) is a set of active zones: a file that
appears or changes activates its polygons and circles (as circumscribed polygons, the whole
circle inside: :func:`cpgplan.airspace.circles.circumscribed_polygon`), one that is
removed lifts them. Soft zones (GeoJSON features with ``cost_per_m``) are no pop-up zones: they
are reported and left out (the graph's costs are fixed when it is built). Zones are named
``STEM`` or ``STEM#k``. Write a file whole and
atomically (to a name starting with a dot, then rename it): dot-files are not
read. A file that cannot be read is reported once per version and ignored (never
a crash); its zones come when a readable version replaces it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from shapely.geometry import Polygon

from cpgplan.airspace.circles import circumscribed_polygon
from cpgplan.errors import CpgError
from cpgplan.airspace.readers import read_zones

POLL_S = 0.2  # how often the folder is looked at, s


@dataclass(frozen=True)
class FolderChange:
    """What one poll found: zones to add or replace ({name: polygon, ENU m}), names to lift, problems."""

    added: dict
    removed: tuple
    problems: tuple

    def __bool__(self) -> bool:
        return bool(self.added or self.removed or self.problems)


class PopupFolder:
    """The zones of a folder's files, ENU m about ``origin``; :meth:`poll` reports changes."""

    def __init__(self, folder, origin):
        self.folder, self.origin = Path(folder), origin
        self._seen: dict[Path, tuple] = {}  # file → (size, mtime_ns) when read
        self._names: dict[Path, tuple] = {}  # file → the zone names it gave

    def poll(self) -> FolderChange:
        added, removed, problems = {}, [], []
        try:
            files = {p: p.stat() for p in self.folder.iterdir() if p.is_file() and not p.name.startswith(".")}
        except OSError as e:
            return FolderChange({}, (), (f"pop-up folder {self.folder}: {e}",))
        for p in list(self._names):
            if p not in files:
                removed += self._names.pop(p)
                self._seen.pop(p, None)
        for p, st in sorted(files.items()):
            stamp = (st.st_size, st.st_mtime_ns)
            if self._seen.get(p) == stamp:
                continue
            self._seen[p] = stamp
            old = self._names.pop(p, ())
            try:
                zones = read_zones(p, self.origin)
            except (CpgError, OSError, ValueError) as e:
                problems.append(f"pop-up zone file {p.name} ignored: {e}")
                removed += old
                continue
            if zones.soft:
                problems.append(f"pop-up zone file {p.name}: {len(zones.soft)} soft zone(s) (cost_per_m) left out: "
                                "pop-up zones are no-fly zones; remove cost_per_m to close them, or put soft zones "
                                "in the config's [cost] (or its --zones files) and rebuild the graph")
            polys = [z.polygon for z in zones.polygons] + [circumscribed_polygon(c.east_m, c.north_m, c.radius_m)
                                                           for c in zones.circles]
            names = tuple(p.stem if len(polys) == 1 else f"{p.stem}#{k}" for k in range(len(polys)))
            self._names[p] = names
            removed += [n for n in old if n not in names]
            added.update(zip(names, (Polygon(q) if not isinstance(q, Polygon) else q for q in polys)))
        return FolderChange(added, tuple(removed), tuple(problems))
