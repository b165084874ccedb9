"""Layer 3, the Core Paths Graph: nodes and Σ (paper Sec. III.A), arc costs, the offline build
and the stored graph files (2-D and 3-D). Imports the arcs and airspace layers and the base modules.
"""
