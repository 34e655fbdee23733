"""From shapes to a world description (numpy/scipy): polygons (Eq. 1-3), the mesher, clumps,
the scene builder, packing.

The growth of a packing to full size needs the DEM and lives in ``taichidem.protocol``.
"""
from taichidem.sample.builder import WorldBuilder
from taichidem.sample.clumps import Clump, clump_from_polygon, disc_clump, make_particle
from taichidem.sample.mesher import (
                                    DEFAULT_ELEMENT_SIZE,
                                    MIN_ELEMENT_ANGLE_DEG,
                                    QUAD_ANGLE_RANGE_DEG,
                                    Mesh,
                                    mesh_polygon,
                                    mesh_quality,
)
from taichidem.sample.packing import (
                                    PAPER_MATERIAL,
                                    SampleSpec,
                                    draw_particles,
                                    draw_shapes,
                                    free_positions,
                                    place_circles,
)
from taichidem.sample.polygons import polygon_area, polygon_centroid, polygon_second_moment, random_polygon
from taichidem.sample.sizes import SizeDistribution
from taichidem.scene import box_walls

__all__ = [
                                    "DEFAULT_ELEMENT_SIZE",
                                    "MIN_ELEMENT_ANGLE_DEG",
                                    "PAPER_MATERIAL",
                                    "QUAD_ANGLE_RANGE_DEG",
                                    "Clump",
                                    "Mesh",
                                    "SampleSpec",
                                    "SizeDistribution",
                                    "WorldBuilder",
                                    "box_walls",
                                    "clump_from_polygon",
                                    "disc_clump",
                                    "draw_particles",
                                    "draw_shapes",
                                    "free_positions",
                                    "make_particle",
                                    "mesh_polygon",
                                    "mesh_quality",
                                    "place_circles",
                                    "polygon_area",
                                    "polygon_centroid",
                                    "polygon_second_moment",
                                    "random_polygon",
]
