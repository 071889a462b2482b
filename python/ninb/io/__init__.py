"""File input/output of ninb.

``ninb.io.raw`` reads and writes BVH files as they are written (hierarchy and
raw Euler/position channel values, no rotation math).
"""
