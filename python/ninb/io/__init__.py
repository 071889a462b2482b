"""File input/output of ninb.

``ninb.io.raw`` reads and writes BVH files as they are written (hierarchy and
raw Euler/position channel values, no rotation math); ``ninb.io.bvh`` turns
them into :class:`~ninb.motion.Motion` objects and back (loading is one native
call per file, or per list of files).
"""
