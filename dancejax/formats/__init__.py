"""What a dance is shown or stored as: the figure (figure), plots (viz), glTF (gltf), the
browser page and its player (page), the video (video), a dance file by its name (files).
Imports ``core`` and ``motion``.
"""
