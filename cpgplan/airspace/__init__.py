"""Layer 1, the airspace Δ: the operational domain and its no-fly zones (paper Sec. II).

:mod:`~cpgplan.airspace.planar` is Δ in the plane, :mod:`~cpgplan.airspace.volumes` the same
zones with altitude bands (3-D); :mod:`~cpgplan.airspace.clearance` the certified distance grid
over Δ; the readers turn zone files (GeoJSON, ED-269, ED-318, geofences) into zones, and
:mod:`~cpgplan.airspace.schedule` says when a zone applies (UTC). Nothing here knows
arcs, graphs or queries: this layer imports only the base modules (errors, geodesy, poses, textfile).
"""
