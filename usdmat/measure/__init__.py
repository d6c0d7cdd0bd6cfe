"""Measured capture: several scans of one sample solved into maps, instead of estimated from one scan.

Turned scans (the lamp is fixed in the scanner, so turning the sample moves the light around it) are registered into
the first scan's frame (`register`) and solved by photometric stereo (`photometric`) for albedo and normals, with gloss
from the glints (`gloss`) and height from the normals (`height`); a black-backing scan or a backlit pair gives opacity
and transmittance (`backing`). `measure_set` (`build`) runs it all on a `ScanSet` (`scanset`) and records which maps
were measured, estimated or default.
"""

from usdmat.measure.build import Measurement, MeasureOptions, measure_set
from usdmat.measure.scanset import ScanSet, read_set

__all__ = ["MeasureOptions", "Measurement", "ScanSet", "measure_set", "read_set"]
