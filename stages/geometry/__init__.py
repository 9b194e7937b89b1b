"""Geometry shared by every stage: polygons and free spaces (``polygons``), visibility
(``visibility``: compiled segment kernels and shapely tests), point sets (``points``)."""
