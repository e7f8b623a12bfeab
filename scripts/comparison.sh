#!/usr/bin/env bash
# The runs and figures behind docs/comparison.md. Each stage skips its finished jobs when re-run.
# Usage:
#   bash scripts/comparison.sh [paper|large|xlarge|anchor|headroom|tables]   (default: all, in that order)
# The distilled heads' rows: the `distil` stage of this script at revision 4b5e28d.
set -euo pipefail
cd "$(dirname "$0")/.."
EVAL="eval.episodes=10 hydra/launcher=joblib hydra.launcher.n_jobs=2 progress=off"
# The best deep RLDC configuration (docs/deep.md): aligned rewards, heuristic-guided exploration,
# dueling double DQN, discount 0.5.
BEST="learner=dqn rewards=aligned learner.explore.guide=1.0 learner.explore.epsilon_start=0.3 learner.sigma=0.5 learner.dueling=true learner.checkpoint_replay=false"
S=runs/sweeps
stage=${1:-all}
if [[ $stage == all || $stage == paper ]]; then
  rldc-train -m algo=greedy seed=0 train.episodes=1 $EVAL name=cmp_paper_greedy
  rldc-train -m $BEST seed=0,1,2,3,4 train.batch_envs=16 train.episodes=100 eval.every=10 $EVAL name=cmp_paper_best
  rldc-train -m ${BEST/rewards=aligned/rewards=paper} seed=0,1,2 train.batch_envs=16 train.episodes=100 eval.every=10 $EVAL name=cmp_paper_dqn_paper
  rldc-train -m learner=tabular learner.state=printed,local seed=0,1,2 train.episodes=300 eval.every=30 $EVAL name=cmp_paper_tabular
fi
if [[ $stage == all || $stage == large ]]; then
  rldc-train -m env=large algo=greedy seed=0 train.slots=50 train.episodes=1 $EVAL name=cmp_large_greedy
  rldc-train -m env=large $BEST seed=0,1,2 train.slots=50 train.batch_envs=8 train.episodes=40 eval.every=5 $EVAL name=cmp_large_best
fi
if [[ $stage == all || $stage == xlarge ]]; then
  rldc-train -m env=xlarge algo=greedy seed=0 train.slots=50 train.episodes=1 eval.episodes=3 hydra/launcher=joblib progress=off name=cmp_xlarge_greedy
  rldc-train -m env=xlarge $BEST seed=0 train.slots=50 train.batch_envs=4 train.episodes=10 eval.every=5 eval.episodes=3 hydra/launcher=joblib progress=off name=cmp_xlarge_best
fi
if [[ $stage == all || $stage == anchor ]]; then
  # Anchored acting: each trained run at several margins, on validation episodes 100-109, then
  # on the reported episodes 0-9 (results beside each run as eval_*.json).
  for scale in paper large; do
    for run in $S/cmp_${scale}_best/*/; do
      for m in 0.1 0.2 0.3 0.5 1; do
        for first in 100 0; do
          rldc-eval run=$run anchor=$m first=$first episodes=10
        done
      done
    done
  done
fi
if [[ $stage == all || $stage == headroom ]]; then
  # The rollout planner over greedy, evaluation episodes 0-9 (10-50 s an episode at the paper
  # scale on one core; 71-93 s with LT alone at env=large).
  export OMP_NUM_THREADS=1
  H=runs/headroom
  mkdir -p $H
  LARGE="--T 50 M=10 N=90 K=10000 W=11200 l_over_q=4"
  python scripts/rollout_headroom.py --episodes 10 --mc 8 > $H/paper_mc8.txt &
  python scripts/rollout_headroom.py --episodes 10 > $H/paper_mc4.txt
  wait
  for s in 8 9 10 11; do
    python scripts/rollout_headroom.py --episodes 10 --mc 8 --seed $s > $H/paper_mc8_seed$s.txt &
    [[ $s == 9 || $s == 11 ]] && wait
  done
  python scripts/rollout_headroom.py --episodes 10 --mc 8 --positions cell --popularity estimated > $H/paper_mc8_estimated_cell.txt &
  python scripts/rollout_headroom.py --episodes 10 --mc 8 --horizon 16 > $H/paper_mc8_h16.txt
  wait
  for d in dc ft lt; do  # one decision at a time
    python scripts/rollout_headroom.py --episodes 10 --mc 8 --decisions $d > $H/paper_mc8_$d.txt
  done
  python scripts/rollout_headroom.py --episodes 3 --mc 8 $LARGE --decisions lt > $H/large_lt.txt
  python scripts/rollout_headroom.py --episodes 2 $LARGE --decisions lt ft > $H/large_lt_ft.txt
  python scripts/rollout_headroom.py --episodes 1 $LARGE --decisions dc > $H/large_dc.txt  # 18 minutes
fi
if [[ $stage == all || $stage == tables ]]; then
  python scripts/learning_curves.py --out docs/figures/learning_paper --title "paper scale (M=3, N=9, K=500)" \
    --series "deep RLDC best (aligned)=$S/cmp_paper_best/*" \
    --series "deep RLDC, paper rewards=$S/cmp_paper_dqn_paper/*" \
    --series "tabular, printed states=$S/cmp_paper_tabular/*state-printed*" \
    --series "tabular, local states=$S/cmp_paper_tabular/*state-local*" \
    --line "greedy=$S/cmp_paper_greedy/*"
  python scripts/learning_curves.py --out docs/figures/learning_paper_s4 --title "paper scale (M=3, N=9, K=500)" \
    --series "deep RLDC best (aligned)=$S/cmp_paper_best/*" --line "greedy=$S/cmp_paper_greedy/*"
  python scripts/learning_curves.py --out docs/figures/learning_large_s4 --title "env=large (M=10, N=90, K=10,000)" \
    --series "deep RLDC best (aligned)=$S/cmp_large_best/*" --line "greedy=$S/cmp_large_greedy/*"
  python scripts/learning_curves.py --out docs/figures/learning_xlarge --title "env=xlarge" \
    --series "deep RLDC best (aligned)=$S/cmp_xlarge_best/*" --line "greedy=$S/cmp_xlarge_greedy/*"
fi
