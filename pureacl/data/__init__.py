"""Real dataset layouts (KITTI cross-view, Ford-CVL), map tiles, and the cross-view sample.

Import the submodules: :mod:`.sample`, :mod:`.kitti`, :mod:`.ford`, :mod:`.tiles`.
"""
