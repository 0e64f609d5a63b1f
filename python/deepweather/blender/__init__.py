"""The Blender side of deepweather: the add-on (``addon/``, a Blender 4.2+ extension) and its
packaging (``build.py``, the ``blender build-extension`` command). Cycles renders of run
folders are in :mod:`deepweather.render`."""
