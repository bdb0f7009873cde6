"""What uses a calibration's depth: registration of ToF depth into another camera
(:mod:`tofcal.depth.register`, on the quad rasterizer of :mod:`tofcal.depth.raster`)."""
