import numpy as np, glob, sys, json
from estimator.rows import read_estimates, ROW_FIELDS
from estimator.metrics import attitude_nees, errors_against_truth, convergence_time_s
from hil.io.truth_file import read_truth
def mc(folder, seeds):
    grids, tcs = [], []
    for s in seeds:
        d = f"{folder}/residuals-seed{s}"
        c = read_estimates(d + "/estimates.csv"); rows = np.column_stack([c[n] for n in ROW_FIELDS])
        truth = read_truth(d + "/capture.truth.csv")
        t, nees = attitude_nees(rows, truth)
        err = errors_against_truth(rows, truth); tcs.append(convergence_time_s(err.t_s, err.attitude_deg))
        grid = np.arange(0.0, 5545.0, 1.0); at = np.clip(np.searchsorted(t, grid), 0, len(t)-1)
        grids.append(np.where(np.abs(t[at]-grid) < 1.0, nees[at], np.nan))
    g = np.array(grids); per = g.mean(0); times = np.arange(g.shape[1]) * 1.0
    return float(np.nanmean(per[times > max(tcs)])), float(np.nanmean(per[times > 2000]))
for folder in sys.argv[1:]:
    print(folder, "seeds1-4", mc(folder, range(1,5)))
