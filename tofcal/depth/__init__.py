"""What makes and uses ToF depth: raw four-bucket frames to depth, amplitude and confidence
(:mod:`tofcal.depth.tof`), registration of ToF depth into another camera
(:mod:`tofcal.depth.register`, on the quad rasterizer of :mod:`tofcal.depth.raster`) and
fusion with stereo into dense depth (:mod:`tofcal.depth.fuse`)."""


def map_in_threads(fn, items, jobs: int):
    """``fn`` over ``items`` in order, on ``jobs`` threads (1: in this thread), as a generator
    (the per-view loop of the depth jobs: numpy and OpenCV release the GIL; threads need no
    spawned interpreter)."""
    jobs = max(1, int(jobs))
    if jobs == 1:
        yield from map(fn, items)
        return
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=jobs)
    try:
        yield from pool.map(fn, items)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)

