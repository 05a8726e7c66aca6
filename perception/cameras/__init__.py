"""Cameras: one interface, backends chosen by ``cameras.type``, a thread per camera, stereo sync."""
