"""The names of the profiles core's model options, in a module light enough for the command line's --help.

Each is checked where it is used (:mod:`layerlux.profiles.model`,
:mod:`layerlux.profiles.diffusion_radiance`).
"""

#: which model of a stack: radiative transfer where it exists, diffusion, or the choice made per stack
MODELS = ("auto", "exact", "diffusion")
#: diffusion's model of finite layers: the blend, the multipole, the two-flux thin-layer model
LAYER_MODELS = ("auto", "diffusion", "thin")
#: "kp": the P1 radiance towards the camera from fluence and flux (Kienle & Patterson 1997);
#: "exitance": their hemispherical exitance C_phi phi + C_E j read as Lambertian;
#: "lambertian": Q = (1 - R_sp) R_d
RADIANCE_MODELS = ("kp", "exitance", "lambertian")
#: "point": the core's dipole and multipole sources; "extended": the beam-integrated source of a half-space
SOURCES = ("point", "extended")
