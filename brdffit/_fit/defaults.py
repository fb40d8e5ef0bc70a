"""Every tolerance, size and threshold of the fit engine, named once.

One line each: what it is and why it has this value. Where a value was chosen by
measurement, the measurement is in ``benchmarks/README.md``, section "Fit engine
constants" (the anchor after each ``bench:``).
"""

# --- solver ---------------------------------------------------------------------------------
SOLVERS = ("lm", "gauss-newton", "dogleg")  # "lm": brdffit's own LM (solver.py); others optimistix
RTOL = 1e-8  # relative tolerance on parameter changes (and on ‖r‖), the Cauchy test
# Absolute floor of the same test: u is O(1) and dimensionless, so a floor equal to RTOL keeps a
# parameter near u = 0 (kd = 0.5) from needing one more step. bench: #atol
ATOL = 1e-8
MAX_STEPS = 256  # solver steps per solve, rejected steps included
TRUST_HIGH_CUTOFF = 0.5  # LM: grow the trust region when actual/predicted reduction > this
TRUST_LOW_CUTOFF = 0.01  # LM: shrink it (and reject the step) when the ratio is below this
TRUST_HIGH_CONSTANT = 3.5  # LM: growth factor of the trust region (optimistix's default)
TRUST_LOW_CONSTANT = 0.25  # LM: shrink factor of the trust region (optimistix's default)
# LM damping λ·s, s = trace(JᵀJ)/P, λ = 1/trust size: starting at 1e3 gives λ₀ = 1e-3, Nielsen's τ
# for a good start (Madsen, Nielsen & Tingleff 2004, §3.2). bench: #lm-damping
TRUST_INITIAL_SIZE = 1e3
NULL_STEP_RTOL = 1e-13  # LM: a step changing the cost by less (relative) is a null step (accepted)
NORMAL_RIDGE = 1e-13  # relative ridge keeping JᵀJ + λI positive definite (rank-deficient J)
NORMAL_BLOCK = 65536  # rows per block of the streamed JᵀJ (normal.py). bench: #normal-block
NORMAL_BLOCK_VALUES = 8192  # the smallest block holds this many values (normal._block_rows)
NORMAL_BLOCK_SPLIT = 16  # blocks of about n/16 rows between the two (normal._block_rows)
# A measurement is padded with masked rows to its size bucket, BUCKET_MIN · BUCKET_GROWTH^k up
# to BUCKET_MAX (larger ones keep their size): one compiled program per bucket.
# bench: #buckets
BUCKET_MIN = 256
BUCKET_GROWTH = 16
BUCKET_MAX = 1 << 17
REUSE_MIN_SLOPE = 1e-6  # |dx/du| below this (relative): JᵀJ w.r.t. x is evaluated directly

# --- starts ---------------------------------------------------------------------------------
GRID_POINTS = 48  # points of the start grid over the shape parameters (all dimensions together)
N_STARTS = 4  # solver starts a single fit takes from the best grid points
BATCH_STARTS = 1  # fit_many's default starts (the best grid point, for throughput). bench: #batch
UNBOUNDED_DECADES = (-2.0, 3.0)  # start grid of an unbounded shape parameter: decades around 1
AMP_MARGIN = 1e-3  # start amplitudes this fraction of the range inside a bounded amplitude's range
AMP_FLOOR = 1e-4  # and this far above the lower bound of an unbounded one (maps are flat at bounds)
GRID_RIDGE = 1e-12  # relative ridge on a grid point's linear amplitude problem (empty lobes)
# Up to this many values the starts are found on all of them; larger data on a strided subsample
# of n / START_FRACTION values within [START_SUBSAMPLE_MIN, SUBSAMPLE]. bench: #subsample
SUBSAMPLE = 4096
START_FRACTION = 8
START_SUBSAMPLE_MIN = 1024
# Start solves on a subsample need only their basin: they stop at these looser tolerances, then
# the best is refined on all data. bench: #start-rtol
START_RTOL = 3e-2
# Starts on all data: the start grid ranks its points on ~GRID_VALUES values (at least
# GRID_ROWS_MIN rows; start._grid_row_count): a 31-channel file's grid on 512 of its rows.
GRID_VALUES = 16384
GRID_ROWS_MIN = 256
START_ATOL = 1e-8
# Several starts on all data: each solved to this looser relative tolerance, then the best one
# refined to RTOL (program._loose_starts_then_refine). bench: #all-data-start-rtol
ALL_DATA_START_RTOL = 1e-2
COST_TIE_RTOL = 1e-12  # starts whose costs differ by less (relative) reached the same optimum

# --- batches (fit_many) ---------------------------------------------------------------------
POOL_LANES = 64  # solves stepped together in the pool of vectorised lanes. bench: #pool
TAIL_NARROWING = 16  # the pool's last phase runs on 1/16 of its lanes (a long last solve)
MAX_WORKERS = 2  # threads solving parts of a pool batch at once. bench: #workers
CHUNK_SIZE = 1  # items vectorised together outside the pool (1: a plain scan). bench: #chunks

# --- statistics and diagnostics -------------------------------------------------------------
RCOND = 1e-13  # eigenvalues of the scaled JᵀJ below this × the largest: not identifiable
NULL_LOADING = 1e-3  # a parameter loading a null direction by more than this is undetermined
AT_BOUND = 1e-6  # relative distance to a bound reported as "at its bound"
LOBE_MIN_SAMPLES = 5  # fewer fitted samples inside the lobe's half maximum: lobe too narrow
GRAZING_DEG = 60.0  # a sample is grazing when θi or θo exceeds this (degrees)
GRAZING_MIN = 10  # fewer grazing samples than this: the Fresnel term is poorly constrained
KS_ON = 1e-6  # a lobe whose ks exceeds this is present (the narrow-lobe note applies)
CORRELATION_MAX = 0.99  # |correlation| of two estimates beyond this: nearly singular covariance
CORRELATION_PAIRS_NAMED = 4  # the strongest pairs a warning names (spectral fits have hundreds)
# A final cost above its start's by more than this (relative, well above rounding of a sum
# over 10⁶ values): the solve made the fit worse, a solver failure.
COST_INCREASE_RTOL = 1e-9
# ... and by more than this absolute cost: below it both costs are round-off (a noise-free
# fit at its exact optimum, RMS residual ~1e-11), where the order of two costs means nothing
COST_INCREASE_ATOL = 1e-18
# Systematic residuals (diagnostics.systematic_residuals): each angle's range cut into this
# many equal bins; a bin is tested with at least RESIDUAL_BIN_MIN values.
RESIDUAL_BINS = 6
RESIDUAL_SAMPLE_MAX = 2048  # samples the residual checks look at (strided): cost independent of N
RESIDUAL_BIN_MIN = 10
# Family-wise false-alarm rate over all bins of one fit (Bonferroni): pure noise warns about
# once in 10³ fits, rarely enough that a warning is worth reading.
RESIDUAL_ALPHA = 1e-3
# Effect-size floor: a bin's mean residual must exceed this fraction of the fit's residual
# RMS; on large data smaller deviations are significant but far below the noise (at 0.2,
# the simulator's stray light, 1e-4 of the signal, warned at grazing on plain plastic).
RESIDUAL_EFFECT = 0.3
# A region the model reproduces to within this fraction of the measured values is not reported:
# what is left is rounding and the solver's tolerance (noise-free data), not model error.
RESIDUAL_EXACT = 1e-6
# Excess-scatter floor (residuals in units of σ): a bin's RMS must exceed this multiple of the
# fit's typical bin's. Simulated cook-torrance sessions reach about 2× in a few grazing bins,
# and 4-12× at polished metal's narrow peak (encoder jitter, which σ leaves out); a lobe the
# model lacks reaches tens of times.
RESIDUAL_SCATTER = 3.0
RESIDUAL_REGIONS = 3  # at most this many regions are reported, strongest first
RESIDUAL_SPAN_MIN_DEG = 1.0  # an angle whose data span less than this (degrees) is not binned

# --- error estimators (errors.py) ------------------------------------------------------------
ERRORS = ("classic", "sandwich", "cluster", "jackknife", "bootstrap")  # fit(errors=...)
# The default keeps classic errors only when χ² of a σ-normalised fit is this likely or more
# under χ²(n − P) (upper tail; the residual checks' family-wise rate, RESIDUAL_ALPHA)
CHI2_ALPHA = 1e-3
# Fewer clusters than this: the default takes the sandwich, not the cluster-robust covariance,
# whose meat then has too few terms (Cameron & Miller 2015, §VI: few clusters over-reject)
CLUSTER_MIN_GROUPS = 5
# More clusters than this (e.g. one per sample of random pairs): CR1, which then agrees with CR3
# (the small-sample difference is O(1/G)) and needs no P × P solve per cluster
CR3_MAX_GROUPS = 2000
ROBUST_SUM_ENTRIES = 1 << 20  # the robust sums' A_g take up to this many entries (robust.py)
DIRECTION_DECIMALS = 6  # incidence directions equal to this many decimals are one cluster
BOOTSTRAP_RESAMPLES = 200  # cluster-bootstrap refits (Efron & Tibshirani 1993, §6.4: 25-200)
BOOTSTRAP_SEED = 0  # the bootstrap's default seed: a fit's errors are reproducible
# Jackknife and bootstrap refits run as fit_many batches of this many items (the last filled up):
# one compiled program for files of up to this many clusters and for any number of resamples
REFIT_BATCH = 16

# --- programs and caches --------------------------------------------------------------------
# A one-off fit (the CLI, one file) finds its starts on all samples up to this many, as fit_many
# does for the same file: one solver stage to compile. bench: #one-off
ONE_OFF_SINGLE_STAGE_N = 16384
# Up to this many samples the geometry is computed inside the fit program (one program less);
# above it by its own compiled call, faster in steady state. bench: #defer-geometry
DEFER_GEOMETRY_N = 32768
BASE_MODELS_KEPT = 64  # base models (fixed/initial values) kept for reuse between fits (LRU)
PROGRAMS_KEPT = 32  # compiled single-fit programs kept per process (LRU)
EXPORTED_KEPT = 32  # deserialised stored programs kept per process (LRU)
