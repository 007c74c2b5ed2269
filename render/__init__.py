"""layerlux.render: meshes, fixed lighting, precomputed transport and the renderer.

The seed paper's sec. 7 as a pipeline of one module per step:

* :mod:`~layerlux.render.mesh` -- :class:`Mesh`: PLY/OBJ/STL/OFF through
  pymeshlab, repaired, scaled to mm, optionally remeshed; per-vertex normals
  and areas; :func:`display_mesh`, a coarser triangulation over a subset of
  the vertices for drawing fast.
* :mod:`~layerlux.render.lighting` -- directional and point lights and a
  lat-long environment map; per-vertex irradiance with the entry Fresnel term
  and shadow-map visibility.
* :mod:`~layerlux.render.transport` -- :class:`Transport`: per vertex and per
  annulus of the profile basis's partition, the sum of irradiance times area
  (compute shader, spatial grid, a brute-force numpy reference, an ``.npz``
  cache keyed by a hash of its inputs).
* :mod:`~layerlux.render.material` -- :func:`material_terms`: what the
  renderer draws of a material, from one forward model (the exact
  multiple-scattering profile, its exit shape for the light's angle, single
  scattering; or the diffusion model, the fast mode).
* :mod:`~layerlux.render.shift` -- the oblique-incidence shift of multiple
  scattering along the light's travel (Wang & Jacques 1995), as a sparse
  directional-derivative operator over the mesh.
* :mod:`~layerlux.render.renderer` -- :class:`Renderer`: the dot product of
  the transports with the material's cell values, the exit term (exact or
  Fresnel-Lambertian), single scattering per pixel and a GGX specular,
  headless through EGL; PNG and EXR output.

Units: mm, mm^2, W mm^-2 (irradiance), W sr^-1 (intensity), W sr^-1 mm^-2
(radiance); colour is the last axis of per-vertex and per-pixel arrays.

    >>> from layerlux.render import load_mesh, Lighting, DirectionalLight, precompute, Renderer
    >>> from layerlux.profiles import LayerStack
    >>> from layerlux.profiles.wavelet import make_basis, choose_r_max
    >>> mesh = load_mesh("sample_data/bunny.ply", size_mm=60)
    >>> stack = LayerStack.from_json("sample_data/two_layer.json")
    >>> basis = make_basis("box", choose_r_max(stack, 0.999, mesh.diameter_mm), 64)
    >>> light = Lighting((DirectionalLight([0.5, -0.6, -0.6], 1.0),))
    >>> transport = precompute(mesh, light, basis.edges_mm, eta=stack.layers[0].eta)
    >>> with Renderer(mesh, transport, light, size=(800, 600)) as r:
    ...     r.set_material(stack, basis)
    ...     image = r.render()        # (600, 800, 4) linear radiance and coverage
"""

from ._gl import GLUnavailableError, create_context
from .lighting import (
    DirectionalLight,
    EnvironmentMap,
    Lighting,
    PointLight,
    VertexIrradiance,
    compute_irradiance,
    fresnel_transmittance,
    load_environment,
    parse_light,
)
from .mesh import (
    MESH_SUFFIXES,
    DisplayMesh,
    Mesh,
    choose_edge_length,
    default_display_faces,
    display_mesh,
    icosphere,
    load_mesh,
    mesh_from_arrays,
    remesh,
)
from .material import MaterialTerms, material_terms
from .renderer import (
    Camera,
    Renderer,
    box_downsample,
    cell_values_of,
    profile_grid_for,
    read_exr,
    srgb_to_linear,
    tonemap,
    write_exr,
    write_png,
)
from .transport import (
    CacheError,
    CorruptCacheError,
    SpatialGrid,
    StaleCacheError,
    Transport,
    default_cache_dir,
    exitance_exact,
    load_or_precompute,
    load_transport,
    precompute,
    save_transport,
    self_disc_weights,
    transport_cells,
    transport_cells_reference,
    transport_key,
)

__all__ = [
    "Mesh",
    "MESH_SUFFIXES",
    "load_mesh",
    "mesh_from_arrays",
    "remesh",
    "icosphere",
    "choose_edge_length",
    "DisplayMesh",
    "display_mesh",
    "default_display_faces",
    "DirectionalLight",
    "PointLight",
    "EnvironmentMap",
    "Lighting",
    "VertexIrradiance",
    "parse_light",
    "load_environment",
    "fresnel_transmittance",
    "compute_irradiance",
    "Transport",
    "SpatialGrid",
    "CacheError",
    "CorruptCacheError",
    "StaleCacheError",
    "transport_cells",
    "transport_cells_reference",
    "self_disc_weights",
    "exitance_exact",
    "transport_key",
    "precompute",
    "load_or_precompute",
    "save_transport",
    "load_transport",
    "default_cache_dir",
    "Camera",
    "Renderer",
    "MaterialTerms",
    "material_terms",
    "cell_values_of",
    "box_downsample",
    "profile_grid_for",
    "srgb_to_linear",
    "tonemap",
    "write_png",
    "write_exr",
    "read_exr",
    "GLUnavailableError",
    "create_context",
]
