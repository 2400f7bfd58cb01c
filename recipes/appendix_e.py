"""Appendix E, Figure 13: TD3 with the Quantile, Big, Truncated and Pooled switches,
d in {0, 2}, N = 5 and M = 25 for the quantile variants (TD3, BTD3: N = 2).

50 runs (run label x environment), 280M environment steps per seed, run one after the other.
BTD3 and the five environments are our choice; with d = 0 the P switch changes nothing, so
QTPTD3 and QBTPTD3 run only with d = 2. See docs/studies.md.

    python recipes/appendix_e.py [key=value ...] [--seeds 0-9]
    tqc-rl train appendix_e [key=value ...] [--seeds 0-9]    # the same runs
    tqc-rl sweep appendix_e --seeds 0-9                       # in parallel on Ray
    tqc-rl plot-study appendix_e runs/appendix_e -o appendix_e.png

The study lives in tqc_rl.train.studies. Values shared by every run
(tests/test_train_recipes.py checks these lines against the registry):

    recipe               = appendix_e
    algorithm            = variant
    seed                 = 0
    random_steps         = 25000
    networks.actor_cells = 256,256
    loss.kappa           = 1.0
    loss.gamma           = 0.99
    replay.batch_size    = 256
    replay.capacity      = 1000000
    optim.actor_lr       = 0.0003
    optim.critic_lr      = 0.0003
    optim.alpha_lr       = 0.0003
    optim.tau            = 0.005
    optim.compile        = true
    eval.interval        = 1000
    eval.episodes        = 10
    eval.final_window    = 100

Runs, by label (tests/test_studies.py checks the labels; a/b/...: one value per environment;
N critics, M atoms, d dropped per critic):

    - TD3: TD3, critics 2x256, N=2, M=1, d=0, pooled=false
    - BTD3: BTD3, critics 3x512, N=2, M=1, d=0, pooled=false
    - QTD3: QTD3, critics 2x256, N=5, M=25, d=0, pooled=false
    - QBTD3: QBTD3, critics 3x512, N=5, M=25, d=0, pooled=false
    - QTTD3 d=0: QTTD3, critics 2x256, N=5, M=25, d=0, pooled=false
    - QTTD3 d=2: QTTD3, critics 2x256, N=5, M=25, d=2, pooled=false
    - QBTTD3 d=0: QBTTD3, critics 3x512, N=5, M=25, d=0, pooled=false
    - QBTTD3 d=2: QBTTD3, critics 3x512, N=5, M=25, d=2, pooled=false
    - QTPTD3 d=2: QTPTD3, critics 2x256, N=5, M=25, d=2, pooled=true
    - QBTPTD3 d=2: QBTPTD3, critics 3x512, N=5, M=25, d=2, pooled=true

Environments (Table 6 steps):

    Hopper-v5: 3M steps
    HalfCheetah-v5: 5M steps
    Walker2d-v5: 5M steps
    Ant-v5: 5M steps
    Humanoid-v5: 10M steps
"""

import sys

from tqc_rl.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", "appendix_e", *sys.argv[1:]]))
