"""The fit's option names and defaults, light enough for the command line's --help (no nlopt, no numpy)."""

#: global stages: name -> nlopt algorithm (None: start the local stage at the template's values; "starts": a
#: layered template under the exact model only, short local rounds from several coat thicknesses, fit/driver.py)
GLOBAL_ALGORITHMS = {"crs2": "GN_CRS2_LM", "mlsl": "GN_MLSL_LDS", "direct": "GN_DIRECT_L", "none": None, "starts": None}
#: local stages: name -> nlopt algorithm ("LM": layerlux's own Levenberg-Marquardt on the residuals, fit/optimize.py)
LOCAL_ALGORITHMS = {"bobyqa": "LN_BOBYQA", "sbplx": "LN_SBPLX", "lbfgs": "LD_LBFGS", "slsqp": "LD_SLSQP", "lm": "LM"}
#: default lowest signal-to-noise ratio of a bin that is fitted
MIN_SNR = 3.0
#: the packets per channel a layered fit's Monte Carlo simulations may use (below 1e4 a simulation's bins near the
#: beam are mostly empty)
MC_PACKETS_RANGE = (10_000, 100_000_000)
