"""Effects computed from slicemaps: one package per effect, arrays in and arrays out.

``shadow`` (transmittance shadows from light-space slicemaps), ``cull`` (culled and clamped
shadow volumes), ``refract`` (glass through a solid slicemap), ``view`` (pictures of slicemaps
and scenes), ``volume`` (volume and centroid with an error bound). Each has a ``run`` module:
``run_<effect>()`` is its command as one library call and ``report()`` the JSON the command
prints. Shared by several: ``light`` (the one Light type), ``camera`` (the pinhole camera),
``scene_pass`` and ``fullscreen`` (GL passes with their vertex shaders), ``defaults`` (the
option defaults and choices the command line declares, importing nothing); their timed stages
are ``timings.Stages``. Shaders sit beside the module that loads them, named
``<effect>.<pass>.<stage>.glsl`` (shared ones ``<pass>.<stage>.glsl``).
"""
