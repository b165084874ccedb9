"""Layer 4, the online query (paper Sec. III.B): enlargement of a stored graph with the measured
and target poses, the A*/Dijkstra search, pop-up restrictions, the route improvement and the
returned trajectories (2-D and 3-D). Imports the graph, arcs and airspace layers and the base modules.
"""
