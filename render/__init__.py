"""Rendering fitted and morphing lattices with Mitsuba 3. ``render.mitsuba_scene`` is the one module
of this package that talks to Mitsuba (through :func:`morph.backend.load`, which sets up LLVM first)."""
