"""Layer 2, the arcs: polynomials in the chord frame, their solution (closed-form cubic, the QP for
higher orders), the vertical profiles of 3-D arcs, their certified admissibility in Δ, obstacle
sides, length bounds, and joining a pose to nodes (paper Sec. III-IV). Imports the airspace layer
and the base modules only.
"""
