"""`layerlux material`: make a layer from its appearance (colour and translucency), or show a material's appearance.

    layerlux material --color 0.8,0.3,0.2 --mfp-mm 2.0 --eta 1.5 --out m.json
    layerlux material --color '#cc4d33' --spread-mm 1.5 --eta 1.4 --thickness-mm 0.3 --over base.json --out m.json
    layerlux material m.json            # each layer's colour, mfp and spread

The colour is the layer's total diffuse reflectance as a half-space per unit
power entering it (linear, or sRGB with --srgb or a #rrggbb colour); the
distance is its transport mean free path (--mfp-mm) or the radius through
which half of that light leaves (--spread-mm).  The inversion is exact under
the chosen model (:mod:`layerlux.profiles.appearance`).
"""

from __future__ import annotations

from ._common import Outputs, add_material_args, check_range, load_material

CHANNELS = ("R", "G", "B")


def register(sub) -> None:
    p = sub.add_parser(
        "material",
        help="a layer from a colour and a translucency distance (or a material's appearance)",
        description=(
            "With --color: invert a colour (the layer's total diffuse reflectance as a half-space, per unit power "
            "entering it) and a translucency distance (--mfp-mm, the transport mean free path 1/(sigma_a + "
            "sigma_s'), or --spread-mm, the radius through which half of that light re-emerges) into sigma_a and "
            "sigma_s' per channel, exactly under the chosen model, and write a material file; --over puts the new "
            "layer on top of an existing material. Without --color: print the appearance of every layer of "
            "MATERIAL.json (or --preset)."
        ),
    )
    add_material_args(p)
    p.add_argument("--color", "--colour", dest="colour", metavar="R,G,B",
                   help="the colour: 3 numbers in [0, 1] (or one for grey), linear unless --srgb; or #rrggbb (sRGB)")  # fmt: skip
    p.add_argument("--srgb", action="store_true", help="the --color numbers are sRGB-encoded (as a colour picker gives)")
    dist = p.add_mutually_exclusive_group()
    dist.add_argument("--mfp-mm", metavar="D[,G,B]",
                      help="transport mean free path 1/(sigma_a + sigma_s'), mm: one distance or 3 (R, G, B)")  # fmt: skip
    dist.add_argument("--spread-mm", metavar="D[,G,B]",
                      help="median exit radius: half the diffuse light leaves within it, mm (one or 3)")  # fmt: skip
    p.add_argument("--tint", metavar="R,G,B",
                   help="multiply the distance per channel by these numbers in (0, 1] (one distance and a colour)")  # fmt: skip
    p.add_argument("--eta", type=float, metavar="N", help="refractive index of the layer (required with --color)")
    p.add_argument("--g", type=float, default=0.0, metavar="G", help="Henyey-Greenstein anisotropy (default 0)")
    p.add_argument("--thickness-mm", type=float, metavar="MM",
                   help="thickness of the new layer, mm (default: a half-space; required with --over)")  # fmt: skip
    p.add_argument("--over", metavar="BASE.json", help="put the new layer on top of this material")
    p.add_argument("--name", help="the material's name")
    p.add_argument("--layer-name", metavar="NAME", help="the new layer's name")
    p.add_argument("--model", choices=("exact", "diffusion", "auto"), default="exact",
                   help="the model the colour is exact under: exact (the tabulated Monte Carlo, eta 1-2, g 0-0.95; "
                   "default), diffusion (the dipole), auto (exact where its tables reach)")  # fmt: skip
    p.add_argument("--out", metavar="material.json", help="write the material file (layerlux.material/1)")
    p.set_defaults(func=run)


def _numbers(text: str, option: str, *, positive: bool = True) -> list[float]:
    import math

    try:
        vals = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise ValueError(f"{option} must be one number or 3 separated by commas, got {text!r}") from None
    if len(vals) not in (1, 3) or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{option} must be one finite number or 3 separated by commas, got {text!r}")
    if positive and any(v <= 0 for v in vals):
        raise ValueError(f"{option} must be > 0 in every channel, got {text!r}")
    return vals * 3 if len(vals) == 1 else vals


def _hex(colour) -> str:
    from layerlux.profiles.appearance import linear_to_srgb

    return "#" + "".join(f"{int(round(255 * float(v))):02x}" for v in linear_to_srgb(colour))


def run(args) -> int:
    if args.colour is None:
        return _show(args)
    return _make(args)


def _show(args) -> int:
    import math

    from layerlux.profiles.appearance import appearance

    made = [x for x in ("srgb", "mfp_mm", "spread_mm", "tint", "eta", "thickness_mm", "over", "out", "layer_name")
            if getattr(args, x) not in (None, False)]  # fmt: skip
    if made:
        raise ValueError(f"--{made[0].replace('_', '-')} makes a layer and needs --color; to show a material give "
                         "only MATERIAL.json (or --preset)")  # fmt: skip
    stack = load_material(args)
    print(f"material: {stack.label}")
    print("appearance of each layer as a half-space: colour = total diffuse reflectance per unit power entering")
    for i, layer in enumerate(stack.layers):
        model = args.model
        try:
            app = appearance(layer, model=model)
        except ValueError as exc:
            raise ValueError(f"layer {i}: {_option_named(str(exc), '--model')}") from None
        thick = "half-space" if layer.semi_infinite else f"{layer.thickness:g} mm"
        print(f"layer {i} ({layer.name or 'unnamed'}, {thick}, eta {layer.eta:g}, g {layer.g:g}; {app.model} model):")
        print(f"  colour (linear) {' '.join(f'{v:.4f}' for v in app.colour)}   sRGB {_hex(app.colour)}")
        print(f"  mfp (mm)        {' '.join(f'{v:.4g}' for v in app.mfp_mm)}")
        spread = " ".join("-" if not math.isfinite(v) else f"{v:.4g}" for v in app.spread_mm)
        print(f"  spread (mm)     {spread}")
    return 0


def _make(args) -> int:
    import math

    import numpy as np

    from layerlux.profiles import Layer, LayerStack, total_reflectance
    from layerlux.profiles.layer import ETA_RANGE, THICKNESS_RANGE
    from layerlux.profiles.appearance import appearance, coefficients, parse_colour, srgb_to_linear

    if args.material or args.preset:
        raise ValueError("--color makes a new layer; put it over an existing material with --over BASE.json")
    if args.eta is None:
        raise ValueError("--eta is required with --color (the index changes the colour a layer has; none is assumed)")
    if args.mfp_mm is None and args.spread_mm is None:
        raise ValueError("--color needs a translucency distance: --mfp-mm D or --spread-mm D")
    check_range(args.eta, "--eta", ETA_RANGE[0], ETA_RANGE[1])
    if not (math.isfinite(args.g) and -1.0 < args.g < 1.0):
        raise ValueError(f"--g must be in (-1, 1), got {args.g:g}")
    check_range(args.thickness_mm, "--thickness-mm", THICKNESS_RANGE[0], THICKNESS_RANGE[1], unit=" mm")
    outputs = Outputs()
    out = outputs.add(args.out, (".json",), "--out")
    values, is_srgb = parse_colour(args.colour, "--color")
    is_srgb = is_srgb or args.srgb
    if np.any(values < 0) or np.any(values > 1):
        raise ValueError(f"--color must be in [0, 1] per channel, got {args.colour!r}")
    colour = srgb_to_linear(values) if is_srgb else values
    kind, text = ("mfp", args.mfp_mm) if args.mfp_mm is not None else ("spread", args.spread_mm)
    option = f"--{kind}-mm"
    dist = np.array(_numbers(text, option))
    if args.tint is not None:
        tint = np.array(_numbers(args.tint, "--tint"))
        if np.any(tint > 1):
            raise ValueError(f"--tint must be in (0, 1] per channel, got {args.tint!r}")
        dist = dist * tint
    base = None
    if args.over is not None:
        base = LayerStack.from_json(args.over)
        if args.thickness_mm is None:
            raise ValueError("--over needs --thickness-mm: the new layer lies on top of the base, so it has a thickness")
    thickness = math.inf if args.thickness_mm is None else args.thickness_mm
    try:
        sa, ssp = coefficients(colour, dist, eta=args.eta, g=args.g, distance=kind, model=args.model)
    except ValueError as exc:
        raise ValueError(_option_named(str(exc), option)) from None
    layer = Layer(sa, ssp, args.eta, thickness, args.g, args.layer_name)
    layers = (layer,) + (base.layers if base is not None else ())
    stack = LayerStack(layers, name=args.name if args.name is not None else (base.name if base is not None else None))
    back = appearance(layer, model=args.model)
    colour_err = float(np.max(np.abs(back.colour - colour)))
    dist_back = back.mfp_mm if kind == "mfp" else back.spread_mm
    dist_err = float(np.max(np.abs(dist_back / dist - 1.0)))
    print(f"layer: colour (linear) {' '.join(f'{v:.4f}' for v in colour)} (sRGB {_hex(colour)}), {kind} "
          f"{' '.join(f'{v:.4g}' for v in dist)} mm, eta {args.eta:g}, g {args.g:g}; {back.model} model")  # fmt: skip
    for name, v in (("sigma_a", sa), ("sigma_s'", ssp)):
        print(f"  {name:9s} {' '.join(f'{x:.6g}' for x in v)} mm^-1")
    print(f"  round trip: colour within {colour_err:.1e}, {kind} within {dist_err:.1e} (relative)")
    if len(stack) > 1 or not layer.semi_infinite:
        # the colour belongs to the layer as a half-space: say what the whole stack looks like where it is cheap
        note = "over " + base.label if base is not None else f"a free slab of {thickness:g} mm"
        print(f"  note: the colour is the layer's as a half-space; as {note} it differs (layerlux profile shows it)")
    else:
        tot = total_reflectance(stack, model="exact" if back.model == "exact" else "diffusion")
        print(f"  total reflectance of the material: {' '.join(f'{v:.4f}' for v in tot)}")
    entry = {
        "layer": 0,
        "colour": values.tolist(),
        "colour_space": "srgb" if is_srgb else "linear",
        "colour_linear": colour.tolist(),
        "distance": kind,
        "distance_mm": dist.tolist(),
        "model": back.model,
        "round_trip": {"colour_abs": colour_err, "distance_rel": dist_err},
        "definition": "colour: total diffuse reflectance of the layer as a half-space per unit power entering; "
        "mfp: 1/(sigma_a + sigma_s'); spread: radius through which half of that light leaves",
    }
    if out is None:
        print("(no --out: nothing written)")
        return 0
    stack.to_json(outputs.temp(out), extra={"appearance": [entry]})
    outputs.commit()
    return 0


def _option_named(message: str, option: str) -> str:
    """The library's message with the CLI's option names."""
    message = message.replace("use model 'diffusion' or 'auto'", "use --model diffusion or --model auto")
    for word, opt in (("colour[", "--color["), ("the exact model's", "--eta/--g: the exact model's")):
        if message.startswith(word):
            return opt + message[len(word):]
    if message.startswith(("mfp distance", "spread distance")):
        return option + message.split("distance", 1)[1]
    return message
