"""Planar knee linkage (cruciate four-bar, patella, quadriceps) and active orthosis: kinematics,
dynamics and the plant node."""
