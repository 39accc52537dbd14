"""Real-model BA check: Ceres (pycolmap 4.2.1, Huber(1), refine focal + extra, 2 threads) on a COLMAP model.
Usage: .venv/bin/python bench/ba/fountain_ceres.py examples/fountain-P11/colmap-incremental OUT_DIR
then compare with: target/bench-fast/examples/ba_bench solve examples/fountain-P11/colmap-incremental --loss huber --threads 2
and `ba_bench rms OUT_DIR` (same RMS code for both)."""
import pycolmap, time, sys
rec = pycolmap.Reconstruction(sys.argv[1])
o = pycolmap.BundleAdjustmentOptions()
o.ceres.loss_function_type = pycolmap.LossFunctionType.HUBER
o.ceres.loss_function_scale = 1.0
o.refine_principal_point = False
o.ceres.solver_options.num_threads = 2
t=time.time()
summary = pycolmap.bundle_adjustment(rec, o)
dt=time.time()-t
rec.write_binary(sys.argv[2])
print("pycolmap time_s=%.3f"%dt)
