"""Procedural cross-view world simulator (``pureacl sim``).

One seed = one town (:func:`pureacl.sim.town.make_town`): a road network with markings, ground
materials and 3-D primitives. :mod:`.render` draws the orthographic satellite view,
:mod:`.raycast` ray-casts the ground cameras of a rig (:mod:`.rigs`), :mod:`.drive` makes
trajectories, GPS and odometry, :mod:`.traffic` the moving objects, and :mod:`.generate` writes
datasets in the KITTI / Ford layouts of :mod:`pureacl.data` plus the plain drive logs.
Submodules are imported explicitly; importing this package loads nothing heavy.
"""
