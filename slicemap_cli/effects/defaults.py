"""The defaults, choices and limits of effect parameters that ``slicemap`` declares options with.

They sit here, not beside the code that uses them, because importing an effect's package loads
numpy and its GL modules, and a command's ``--help`` must load neither (``slicemap refract
--help`` reads ``REFRACT_KERNEL_RADIUS`` for its ``--smoothing`` default;
tests/test_cli_startup.py checks). This module imports nothing. Each effect imports its values
from here under its usual name (``effects.refract.DEFAULT_KERNEL_RADIUS`` is
``REFRACT_KERNEL_RADIUS``), so the library and the command line read one value.
"""

# -- refract -----------------------------------------------------------------------------------

#: Vertical field of view of the default refraction camera (degrees): a little narrower than the
#: other renderers' (``effects.refract.backdrop`` says how it frames the object).
REFRACT_FOV = 35.0

#: Default radius (voxels) of the kernel whose gradient gives exit normals. Against the exact
#: normals of the sample creature at 192^3: median error 7 degrees at R = 2, 2.6 at R = 3,
#: 1.3 at R = 4; the cost grows as R^3.
REFRACT_KERNEL_RADIUS = 3.0

#: Depth-peeled layers of the exact surface searched for exits (at most ``REFRACT_MAX_LAYERS``).
REFRACT_LAYERS = 6
REFRACT_MAX_LAYERS = 8

# -- shadow ------------------------------------------------------------------------------------

#: Where the light grid's columns go (``effects.shadow.fit_light_grid``): over the part of the
#: light's view where a shadow can fall, or over the whole scene.
SHADOW_LIGHT_FITS = ("shadows", "scene")

#: Which objects ``--opacity`` overrides: only the non-opaque ones, or every object.
SHADOW_OPACITY_SCOPES = ("transparent", "all")

# -- cull --------------------------------------------------------------------------------------

#: The sample room's suggested light (travelling down, a little towards +x and -z).
CULL_LIGHT_DIRECTION = (0.3, -1.0, -0.2)

#: The receiver slicemap's grid kinds (``effects.cull.build_receiver_map``).
CULL_RECEIVER_GRIDS = ("regular", "fitted")
