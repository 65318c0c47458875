"""Scene formats other than Tessera's own: ``pov.py`` writes a scene as POV-Ray 3.7 SDL
(``tessera export --pov``), ``cs1230/`` reads the Brown CSCI 1230 course's scenefiles
(``tessera convert``, and every place that accepts a scene). ``table.py`` is the one list
of every file format Tessera reads and writes (scenes, meshes, textures, output images),
served at ``GET /v1/formats``."""
