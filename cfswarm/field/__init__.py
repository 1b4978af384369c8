"""Virtual scalar fields: load, sample and sense them, make and save them.

    from cfswarm.field import ScalarField, load_field
    field = load_field("fields/heat.npy", arena, prefer="low", noise=0.5)
    values = field.sample(positions_m)          # (n, 2) metres → (n,) field units

Orientation: ``values[iy, ix]`` with row 0 at the arena's y_min (.npy, .csv); a .png's top row
is y_max. See docs/fields.md.
"""

from cfswarm.field.io import FIELD_SUFFIXES, load_field, read_values, save_field
from cfswarm.field.preview import write_preview
from cfswarm.field.scalar import ScalarField

__all__ = [
    "FIELD_SUFFIXES",
    "ScalarField",
    "load_field",
    "read_values",
    "save_field",
    "write_preview",
]
