"""The 3D scene and per-browser GUI (viser): meshes, the scene graph, the control panel."""
