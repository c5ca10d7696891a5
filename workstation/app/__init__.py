"""The composition root: the command line (``cli``) and ``serve``, which wires the loop, scene, API and recorder."""
