"""Geometry shared by method, simulator and station: edges, neighbour search."""
