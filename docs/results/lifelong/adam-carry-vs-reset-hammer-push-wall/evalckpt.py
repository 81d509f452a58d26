"""usage: evalckpt.py RUN_DIR CKPT ROW: success of the learner in CKPT on the run's tasks, with the seeds of row ROW."""
import sys
import torch
from configs import RunFolder
from configs.compose import compose
from lifelong.config import LifelongConfig
from lifelong.data import derive_seed
from lifelong.run import make_learner
from envs.metaworld import EvalPool, get_benchmark

torch.set_num_threads(1)
def main():
    run = RunFolder.open(sys.argv[1]); ckpt = sys.argv[2]; row = int(sys.argv[3])
    cfg = compose(LifelongConfig, [run.load_config()])
    names = list(get_benchmark(cfg.benchmark, list(cfg.tasks) if cfg.tasks else None).tasks)  # one-hot order
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    learner = make_learner(cfg, len(names))
    learner.load_state_dict(state["state_dict"])
    learner.eval()
    pool = EvalPool(workers=1)
    res = pool.evaluate(learner.act, tasks=names, task_ids=list(range(len(names))), episodes=cfg.eval.episodes,
                        max_steps=cfg.eval.max_steps, seed=derive_seed(cfg.seed, "eval", row))
    pool.close()
    print(sys.argv[1], "epoch", state["epoch"], {t: float(r.mean()) for t, r in zip(names, res)}, flush=True)


if __name__ == '__main__':
    main()
