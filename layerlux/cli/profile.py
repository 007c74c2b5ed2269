"""`layerlux profile`: totals and the radial profile of a layered material."""

from __future__ import annotations

from layerlux import profiles  # a lazy package: the physics is imported by run()

from ._common import Outputs, add_material_args, check_range, load_material

CHANNELS = ("R", "G", "B")


def register(sub) -> None:
    p = sub.add_parser(
        "profile",
        help="total reflectance/transmittance and R(r) of a layered material",
        description=(
            "Print the total diffuse reflectance (and transmittance of a finite stack) per "
            "channel, and optionally write R(r) as CSV and a log-scale plot. Radii in mm, "
            "R(r) in mm^-2 per unit power entering the surface; with --view-deg also "
            "Q(r) = pi L / P, the radiance a camera sees per unit incident power. The model "
            "that served each layer is printed and written."
        ),
    )
    add_material_args(p)
    p.add_argument("--out", metavar="profile.csv", help="write r_mm and R (and T) per channel as CSV")
    p.add_argument("--plot", metavar="profile.png", help="write a log-scale plot of R(r) per channel")
    p.add_argument(
        "--r-max",
        type=float,
        metavar="MM",
        help="largest radius written (default: the radius holding 99.9%% of the reflected energy "
        "in the most translucent channel)",
    )
    p.add_argument("--samples", type=int, default=4096, metavar="N", help="radii written, evenly spaced (default 4096)")
    p.add_argument("--method", choices=("qfht", "fftlog"), default="qfht",
                   help="inverse Hankel transform of the diffusion model")  # fmt: skip
    p.add_argument("--model", choices=profiles.MODELS, default="auto",
                   help="exact (radiative transfer: the tabulated Monte Carlo of a half-space), diffusion (dipole, "
                   "multipole, thin layer), or auto (exact where it exists; default)")  # fmt: skip
    p.add_argument("--tolerance", type=float, default=0.02, metavar="REL",
                   help="relative error a model may have for --model auto (default 0.02): a half-space is drawn by "
                   "diffusion in each channel where its measured error is within it (>= 44%% near the beam at any albedo, so "
                   "below that auto stays exact)")  # fmt: skip
    p.add_argument("--view-deg", type=float, metavar="DEG",
                   help="also write and plot Q(r) = pi L / P towards a camera at this angle from the normal")  # fmt: skip
    p.add_argument("--compare", action="store_true",
                   help="overlay (and write) the other model: diffusion under exact, exact under diffusion")  # fmt: skip
    p.add_argument(
        "--basis",
        type=int,
        metavar="N",
        help="also project R(r) onto the renderer's basis of N functions and overlay the reconstruction "
        "on the plot (and its columns in the CSV)",
    )
    p.add_argument(
        "--basis-kind",
        choices=("box", "haar"),
        default="box",
        help="basis for --basis: box (geometric partition, the default) or haar (the paper's Table 2)",
    )
    p.set_defaults(func=run)


#: the most radii --samples may ask for (a million radii is a 100 MB CSV)
MAX_SAMPLES = 1_000_000


def run(args) -> int:
    import numpy as np

    from layerlux.profiles.wavelet import choose_r_max, make_basis

    outputs = Outputs()
    out = outputs.add(args.out, (".csv",), "--out")
    plot = outputs.add(args.plot, (".png",), "--plot")
    if not 2 <= args.samples <= MAX_SAMPLES:
        raise ValueError(f"--samples must be an integer in [2, {MAX_SAMPLES}], got {args.samples}")
    check_range(args.r_max, "--r-max", 1e-6, 1e5, unit=" mm")  # 1 nm to 100 m
    if args.basis is not None and not (1 <= args.basis <= 256):
        raise ValueError(f"--basis must be a number of functions in 1..256, got {args.basis}")
    if not (0.0 < args.tolerance < 1.0):
        raise ValueError(f"--tolerance must be a relative error in (0, 1), got {args.tolerance}")
    if args.view_deg is not None and not (0.0 <= args.view_deg < 90.0):
        raise ValueError(f"--view-deg must be an angle in [0, 90) degrees, got {args.view_deg}")
    stack = load_material(args)
    kw = dict(model=args.model, tolerance=args.tolerance)
    used = profiles.models_used(stack, args.model, tolerance=args.tolerance)
    other = "diffusion" if used[0][0].startswith("exact") else "exact"
    if args.compare and other == "exact" and not profiles.models_used(stack, "exact")[0][0].startswith("exact"):
        raise ValueError(f"--compare: {profiles.models_used(stack, 'exact')[0][0]}, so there is nothing to compare")

    if used[0][0] == "exact (Monte Carlo)":
        import sys

        from layerlux.profiles import layered_mc

        eff = profiles.LayerStack([layer for layer, _, _ in profiles.effective_layers(stack)])
        secs = layered_mc.events_estimate(eff) / layered_mc.EVENTS_PER_SECOND
        print(f"exact model: simulating {layered_mc.DEFAULT_PACKETS:.3g} packets per distinct channel "
              f"(about {secs:.0f} s each)", file=sys.stderr, flush=True)  # fmt: skip
    R_tot = profiles.total_reflectance(stack, **kw)
    T_tot = profiles.total_transmittance(stack, **kw)
    r99 = profiles.energy_radius(stack, 0.999)
    print(f"material: {stack.label}")
    print("model: " + "; ".join(f"layer {i + 1}: {_channels_text(u)}" for i, u in enumerate(used)))
    for i, layer in enumerate(stack.layers):
        thick = "semi-infinite" if layer.semi_infinite else f"{layer.thickness:g} mm"
        print(
            f"  layer {i + 1}: {layer.name or '-'}, {thick}, eta {layer.eta:g}, "
            f"sigma_a {np.array2string(layer.sigma_a, precision=4)}, "
            f"sigma_s' {np.array2string(layer.sigma_s_prime, precision=4)} mm^-1"
        )
    print("channel   total R    total T    r(99.9% energy) mm")
    for c, name in enumerate(CHANNELS):
        print(f"  {name}      {R_tot[c]:.6f}   {T_tot[c]:.6f}   {r99[c]:.4g}")

    approx = None
    if args.basis is not None:
        basis = make_basis(args.basis_kind, choose_r_max([stack]), args.basis)
        grid = np.linspace(0.0, basis.edges_mm[-1], 8192)
        coeffs = basis.project(grid, profiles.reflectance(stack, grid, method=args.method, **kw))
        print(
            f"basis: {args.basis_kind}, {basis.n_functions} functions on [0, {basis.edges_mm[-1]:.4g}] mm "
            f"(99.9% energy radius of the most translucent channel)"
        )
        print("  edge-response error per channel: " + ", ".join(f"{100 * e:.3g}%" for e in _edge_errors(basis, coeffs, grid, stack, kw)))

    if out is None and plot is None:
        return 0
    r_max = args.r_max if args.r_max is not None else float(np.max(r99))
    r = np.linspace(0.0, r_max, args.samples)
    R = profiles.reflectance(stack, r, method=args.method, **kw)
    finite = not stack.semi_infinite
    T = profiles.transmittance(stack, r, method=args.method, **kw) if finite else None
    extra_cols: list[tuple] = []
    if args.compare:
        extra_cols.append((f"R_{other}", profiles.reflectance(stack, r, method=args.method, model=other), "--"))
    if args.view_deg is not None:
        Q = profiles.radiance(stack, r, view_deg=args.view_deg, **kw)
        extra_cols.append((f"Q_view{args.view_deg:g}", Q, "-."))
        peak = profiles.radiance_peak(stack, view_deg=args.view_deg, **kw)
        if np.any(peak > 0):
            print("  single scattering leaving at r = 0 (int Q dA): " + ", ".join(f"{p:.4g}" for p in peak))
        if args.compare:
            Qo = profiles.radiance(stack, r, view_deg=args.view_deg, model=other)
            extra_cols.append((f"Q_view{args.view_deg:g}_{other}", Qo, ":"))
    if args.basis is not None:
        inside = r <= basis.edges_mm[-1]
        approx = np.zeros_like(R)
        approx[:, inside] = basis.reconstruct(coeffs, r[inside])

    for name, arr in [("R", R), ("T", T)] + [(n, a) for n, a, _ in extra_cols]:
        if arr is not None and not np.all(np.isfinite(arr)):
            raise ValueError(f"material {stack.label}: {name}(r) is not finite for these coefficients; nothing written")
    if out is not None:
        cols = [r] + list(R) + (list(T) if finite else []) + (list(approx) if approx is not None else [])
        header = "r_mm," + ",".join(f"R_{c}_per_mm2" for c in "rgb")
        if finite:
            header += "," + ",".join(f"T_{c}_per_mm2" for c in "rgb")
        if approx is not None:
            header += "," + ",".join(f"R_basis{args.basis}_{c}_per_mm2" for c in "rgb")
        for name, arr, _ in extra_cols:
            cols += list(arr)
            header += "," + ",".join(f"{name}_{c}_per_mm2" for c in "rgb")
        footer = "model: " + "; ".join(f"layer {i + 1}: {_channels_text(u)}" for i, u in enumerate(used))
        np.savetxt(outputs.temp(out), np.column_stack(cols), delimiter=",", header=header, comments="",
                   fmt="%.9g", footer="# " + footer)  # fmt: skip
    if plot is not None:
        extra = [(f"{args.basis_kind} {args.basis}", approx, ":")] if approx is not None else []
        extra += [(name.replace("_", " "), arr, ls) for name, arr, ls in extra_cols]
        plot_profile(outputs.temp(plot), stack, r, R, T, extra=extra, model=_channels_text(used[0]))
    outputs.commit()
    return 0


def _channels_text(per_channel: list[str]) -> str:
    """One model name, or 'R: ..., G: ..., B: ...' when the channels differ."""
    if len(set(per_channel)) == 1:
        return per_channel[0]
    return ", ".join(f"{c}: {m}" for c, m in zip(CHANNELS, per_channel))


def _edge_errors(basis, coeffs, grid, stack, kw):
    """Half-plane edge-response error of the basis approximation, per channel
    (max |difference| / max exact response, s in [-r_max/2, r_max/2])."""
    import numpy as np

    from layerlux.profiles.wavelet import edge_response

    r_max = float(basis.edges_mm[-1])
    s = np.linspace(-0.5 * r_max, 0.5 * r_max, 101)
    exact = edge_response(grid, profiles.reflectance(stack, grid, **kw), s)
    approx = basis.edge_response(coeffs, s)
    return np.max(np.abs(approx - exact), axis=1) / np.max(np.abs(exact), axis=1)


def plot_profile(path, stack, r, R, T=None, *, extra=None, model: str | None = None) -> None:
    """Log-scale R(r) (and T(r)) per channel, the layers named in the title.

    ``extra``: optional list of (label, (3, n) array, linestyle) overlays.
    """
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = ("tab:red", "tab:green", "tab:blue")
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    pos = R[R > 0]
    floor = max(float(pos.max()) * 1e-8, float(pos.min())) if pos.size else 1e-12
    for c, col in enumerate(colours):
        ax.semilogy(r, np.maximum(R[c], floor * 0.1), color=col, lw=1.6, label=f"R ({'RGB'[c]})")
        if T is not None:
            ax.semilogy(r, np.maximum(T[c], floor * 0.1), color=col, lw=1.2, ls="--", label=f"T ({'RGB'[c]})")
    for label, arr, ls in extra or ():
        for c, col in enumerate(colours):
            ax.semilogy(r, np.maximum(arr[c], floor * 0.1), color=col, lw=1.0, ls=ls, label=f"{label} ({'RGB'[c]})")
    ax.set_ylim(bottom=floor)
    ax.set_xlabel("r (mm)")
    ax.set_ylabel("R(r), T(r), Q(r)  (mm$^{-2}$)")
    ax.set_title(stack.label + (f"  [{model}]" if model else ""), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
