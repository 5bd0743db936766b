import time, numpy as np, torch
from cw_server.model.kinds import load_world_model
from cw_server.paths import REFERENCE_CHECKPOINT, REFERENCE_TASK
from cw_server.planning.cem import CEMPlanner, CEMConfig
from cw_server.planning.runner import run_pairs_parallel
from cw_server.data.pairs import load_pairs
from cw_server.env import make_env
torch.set_num_threads(1)
ref = load_world_model(REFERENCE_CHECKPOINT); onx = load_world_model("/tmp/ref.onnx.tar")
pairs = load_pairs(REFERENCE_TASK).with_offset(12)[:2]
envs = [make_env(REFERENCE_TASK, modalities=ref.config.modalities) for _ in range(2)]
out = {}
for name, m in (("torch", ref.model), ("onnx", onx.model)):
    t = time.time()
    recs = run_pairs_parallel(envs, CEMPlanner(m, CEMConfig(seed=0)), pairs, threads=1)
    out[name] = recs
    print(name, time.time() - t, [(r.success, r.steps) for r in recs])
for a, b in zip(out["torch"], out["onnx"]):
    n = min(len(a.actions), len(b.actions))
    d = np.abs(np.array(a.actions[:n]) - np.array(b.actions[:n])).max()
    print("max action diff", d, "cost diff", np.abs(np.array(a.costs[:n]) - np.array(b.costs[:n])).max())
