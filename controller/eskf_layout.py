"""The compiled ESKF's state layout, shared by :mod:`controller.eskf_kernels` and
:class:`controller.eskf.CompiledEskfEstimator`: the plain-float state in one float64 array ``x``,
the counters in one int64 array ``ni``, and the columns of the two rings (IMU samples and outputs
waiting for the fusion horizon). One place, so the kernels and the Python properties over the same
arrays cannot drift apart. No numba here."""

X_P, X_V, X_QF, X_B, X_ABZ, X_BB, X_TF, X_HOR = 0, 3, 6, 10, 13, 14, 15, 16
X_PO, X_VO, X_Q, X_RATE, X_ACC = 17, 20, 23, 27, 30
X_CUMP, X_CUMV, X_WIN, X_PEND, X_OUT_T_PREV, X_SUMS = 33, 36, 39, 43, 49, 50
X_TLAST, X_GRAV, X_TAU, X_CLIP_SIGMA_RATE, X_MAG = 57, 58, 59, 60, 61
X_ACCEL_CLIP, X_ACCEL_REJECT, X_GYRO_LIMIT = 64, 65, 66  # the front end's limits
X_SIZE = 68
N_IMU_HEAD, N_IMU_COUNT, N_OUT_HEAD, N_OUT_COUNT, N_FILTER, N_ACC, N_SNAP, N_HAS_OUT_T = 0, 1, 2, 3, 4, 5, 6, 7
N_BATCH, N_MAG_DUE, N_MAG_DECIMATION = 8, 9, 10
N_SIZE = 11
#: IMU ring rows: t, kind, dt, f (3, FLU), ω (3, FLU, not de-biased), has_mag, mag (3, FLU).
IMU_COLS = 13
KIND_SAMPLE, KIND_FIRST, KIND_CLIP = 0.0, 1.0, 2.0
#: Output ring rows: t, p_out (3), v_out (3), the sample's rotation δ (4), Σ corrections p (3), v (3).
OUT_COLS = 17
