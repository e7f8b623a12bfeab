#!/usr/bin/env bash
# Regenerate the tables and learning curves of docs/comparison.md (issue 9): paper scale (5 seeds
# for the best deep RLDC, 3 for the other learners), large and xlarge. About 75 minutes of wall
# time on 2 cores; each stage skips finished jobs when re-run (sweep re-run). Usage:
#   bash scripts/comparison.sh [paper|large|xlarge|anchor|headroom|distil|tables]   (default: all, in that order)
set -euo pipefail
cd "$(dirname "$0")/.."
EVAL="eval.episodes=10 hydra/launcher=joblib hydra.launcher.n_jobs=2 progress=off"
# The best deep RLDC configuration found (docs/deep.md): aligned rewards, heuristic-guided
# exploration, dueling double DQN, discount 0.5.
BEST="learner=dqn rewards=aligned learner.guide=1.0 learner.epsilon_start=0.3 learner.sigma=0.5 learner.dueling=true learner.checkpoint_replay=false"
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
  # Anchored acting: the trained runs at several margins, validation episodes then reported ones.
  S=runs/sweeps
  for scale in paper large; do
    python scripts/anchor_sweep.py $S/cmp_${scale}_best/* --first 100 --margins 0 0.1 0.2 0.3 0.5 1 inf | tee $S/anchor_${scale}_validation.md
    python scripts/anchor_sweep.py $S/cmp_${scale}_best/* --first 0 --margins 0 0.1 0.2 0.3 0.5 1 inf | tee $S/anchor_${scale}_evaluation.md
  done
fi
if [[ $stage == all || $stage == headroom ]]; then
  # The rollout planner over greedy (10-50 s an episode on one core at the paper scale;
  # 8-9 minutes an episode at env=large with LT and FT only).
  export OMP_NUM_THREADS=1
  python scripts/rollout_headroom.py --episodes 10 > docs/figures/rollout_headroom_paper.txt &
  python scripts/rollout_headroom.py --episodes 10 --mc 8 > docs/figures/rollout_headroom_paper_mc8.txt
  wait
  for pop in estimated unknown; do
    python scripts/rollout_headroom.py --episodes 10 --popularity $pop > docs/figures/rollout_headroom_paper_$pop.txt &
  done
  wait
  python scripts/rollout_headroom.py --episodes 10 --mc 8 --popularity estimated > docs/figures/rollout_headroom_paper_mc8_estimated.txt &
  python scripts/rollout_headroom.py --episodes 10 --horizon 4 > docs/figures/rollout_headroom_paper_h4.txt
  wait
  python scripts/rollout_headroom.py --episodes 10 --horizon 16 > docs/figures/rollout_headroom_paper_h16.txt &
  python scripts/rollout_headroom.py --episodes 10 --mc 8 --horizon 16 > docs/figures/rollout_headroom_paper_mc8_h16.txt
  wait
  # What the planner reads: devices drawn inside their observed cells (with the hidden and the
  # estimated type ranking); then four more planner seeds (the futures) for an interval over seeds.
  python scripts/rollout_headroom.py --episodes 10 --mc 8 --positions cell > docs/figures/rollout_headroom_paper_mc8_cell.txt &
  python scripts/rollout_headroom.py --episodes 10 --mc 8 --positions cell --popularity estimated > docs/figures/rollout_headroom_paper_mc8_estimated_cell.txt
  wait
  for s in 8 9 10 11; do
    python scripts/rollout_headroom.py --episodes 10 --mc 8 --seed $s > docs/figures/rollout_headroom_paper_mc8_seed$s.txt &
    [[ $s == 9 || $s == 11 ]] && wait
  done
  for d in dc ft lt; do  # one decision at a time: which decision holds the headroom (1-2 minutes each)
    python scripts/rollout_headroom.py --episodes 10 --mc 8 --decisions $d > docs/figures/rollout_headroom_paper_mc8_$d.txt
  done
  python scripts/rollout_headroom.py --episodes 2 --T 50 M=10 N=90 K=10000 W=11200 l_over_q=4 --decisions lt ft > docs/figures/rollout_headroom_large_lt_ft.txt
  python scripts/rollout_headroom.py --episodes 3 --mc 8 --T 50 M=10 N=90 K=10000 W=11200 l_over_q=4 --decisions lt > docs/figures/rollout_headroom_large_lt.txt
  python scripts/rollout_headroom.py --episodes 1 --T 50 M=10 N=90 K=10000 W=11200 l_over_q=4 --decisions dc > docs/figures/rollout_headroom_large_dc.txt  # 18 minutes
fi
if [[ $stage == all || $stage == distil ]]; then
  # Approximate policy iteration with rollouts (about 15 minutes a run on one core; the
  # single-decision runs below about 55 minutes each).
  export OMP_NUM_THREADS=1
  python scripts/rollout_distil.py --seed 0 --no-rule --margins 0 25 50 100 200 400 --episodes 60 --out runs/distil_norule/s0 &
  python scripts/rollout_distil.py --seed 1 --no-rule --margins 0 25 50 100 200 400 --episodes 60 --out runs/distil_norule/s1
  wait
  python scripts/rollout_distil.py --seed 0 --margins 0 25 50 100 200 400 --episodes 60 --out runs/distil/s0 &
  python scripts/rollout_distil.py --seed 2 --mc 8 --margins 0 25 50 100 200 400 --episodes 40 --out runs/distil_mc8/s2
  wait
  python scripts/rollout_distil.py --seed 3 --mc 8 --margins 0 25 50 100 200 400 --episodes 40 --out runs/distil_mc8/s3
  mkdir -p runs/distil_pool/ft64 && cp runs/distil_norule/s1/data.npz runs/distil_pool/ft64/
  python scripts/rollout_distil.py --seed 0 --no-rule --hidden 64 --epochs 5 --learn ft --pool runs/distil_norule/s0 \
    --margins 25 50 100 200 --out runs/distil_pool/ft64
  # One decision at a time, with more futures per label (LT alone: 10 candidates; DC alone: 19).
  python scripts/rollout_distil.py --seed 40 --plan lt --mc 32 --episodes 240 --margins 0 25 50 100 200 400 --out runs/distil_lt/s40 &
  python scripts/rollout_distil.py --seed 30 --plan dc --mc 16 --episodes 240 --margins 0 25 50 100 200 400 --out runs/distil_dc/s30
  wait
  for d in lt dc; do  # smaller heads on the same data (a fit and an evaluation, about a minute)
    seed=$([[ $d == lt ]] && echo 40 || echo 30)
    mkdir -p runs/distil_${d}_small && cp runs/distil_$d/s$seed/data.npz runs/distil_${d}_small/
    python scripts/rollout_distil.py --seed $seed --plan $d --hidden 64 --epochs 5 --margins 0 25 50 100 200 400 --out runs/distil_${d}_small
  done
  python scripts/rollout_distil.py --seed 41 --episodes 0 --pool runs/distil_lt/s40 runs/distil_dc/s30 --learn lt dc \
    --margins 0 25 50 100 200 400 --out runs/distil_ltdc
  # Why the heads fail: label noise, layouts or the objective (a few minutes each).
  for a in "runs/distil_lt/s40" "runs/distil_lt/s40 --floor 50" "runs/distil_dc/s30" "runs/distil_dc/s30 --floor 50"; do
    python scripts/distil_diagnose.py $a
  done > docs/figures/distil_diagnose.txt
  # Many layouts: greedy episodes with 8 labelled slots each, 8 futures, gains floored at -50
  # (about 50 minutes each).
  python scripts/rollout_distil.py --seed 60 --episodes 5000 --label-slots 8 --mc 8 --plan lt --floor 50 \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_lt/s60 &
  python scripts/rollout_distil.py --seed 70 --episodes 3500 --label-slots 8 --mc 8 --plan dc --floor 50 \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_dc/s70
  wait
  python scripts/rollout_distil.py --seed 61 --episodes 5000 --label-slots 8 --mc 8 --plan lt --floor 50 \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_lt/s61 &
  python scripts/rollout_distil.py --seed 62 --episodes 5000 --label-slots 8 --mc 8 --plan lt --floor 50 \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_lt/s62
  wait
  python scripts/rollout_distil.py --seed 63 --episodes 5000 --label-slots 8 --mc 8 --plan lt --floor 50 \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_lt/s63 &
  python scripts/rollout_distil.py --seed 64 --episodes 5000 --label-slots 8 --mc 8 --plan lt --floor 50 \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_lt/s64
  wait
  # The same data without the floor (a refit, about a minute), then 50 evaluation episodes.
  for s in 60 61 62 63 64; do
    mkdir -p runs/distil_layouts_lt_nf/s$s && cp runs/distil_layouts_lt/s$s/data.npz runs/distil_layouts_lt_nf/s$s/
    python scripts/rollout_distil.py --seed $s --episodes 5000 --label-slots 8 --mc 8 --plan lt \
      --margins 0 25 50 100 200 400 --out runs/distil_layouts_lt_nf/s$s
    python scripts/rollout_distil.py --out runs/distil_layouts_lt_nf/s$s --evaluate 0 50 --margins 0 25 50 100
  done
  mkdir -p runs/distil_layouts_dc_nf/s70 && cp runs/distil_layouts_dc/s70/data.npz runs/distil_layouts_dc_nf/s70/
  python scripts/rollout_distil.py --seed 70 --episodes 3500 --label-slots 8 --mc 8 --plan dc \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_dc_nf/s70
  # session 8: the five LT runs' data pooled (25,000 layouts, one fit; 2 x 128 and 2 x 256)
  L=runs/distil_layouts_lt_nf
  python scripts/rollout_distil.py --seed 66 --episodes 0 --plan lt --pool $L/s6{0,1,2,3,4} \
    --margins 0 25 50 100 --out runs/distil_layouts_lt_pool5
  python scripts/rollout_distil.py --seed 67 --episodes 0 --plan lt --hidden 256 --pool $L/s6{0,1,2,3,4} \
    --margins 0 25 --out runs/distil_layouts_lt_pool5_h256
  for r in runs/distil_layouts_lt_pool5 runs/distil_layouts_lt_pool5_h256; do
    python scripts/rollout_distil.py --out $r --evaluate 0 50 --margins 0
  done
  # the paper-scale LT heads at env=large, zero-shot (their input widths match)
  for r in $L/s6{0,1,2,3,4} runs/distil_layouts_lt_pool5; do
    python scripts/rollout_distil.py --out $r --evaluate 0 50 --margins 0 --tag large \
      M=10 N=90 K=10000 W=11200 l_over_q=4 T=50
  done
  python scripts/distil_table.py $L/s6? --wide 0 50 --suffix _large > docs/figures/distil_layouts_lt_large_zeroshot.md
  # FT with many layouts (5,000 greedy episodes x 8 labelled slots), alone and with LT heads
  python scripts/rollout_distil.py --seed 80 --episodes 5000 --label-slots 8 --mc 8 --plan ft \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_ft/s80 &
  python scripts/rollout_distil.py --seed 81 --episodes 5000 --label-slots 8 --mc 8 --plan ft \
    --margins 0 25 50 100 200 400 --out runs/distil_layouts_ft/s81
  wait
  for s in 80 81; do
    python scripts/rollout_distil.py --out runs/distil_layouts_ft/s$s --evaluate 0 50 --margins 50 100
    python scripts/rollout_distil.py --out runs/distil_layouts_lt_pool5 --evaluate 0 50 --margins 50 100 \
      --with runs/distil_layouts_ft/s$s
    python scripts/rollout_distil.py --out $L/s$((s - 20)) --evaluate 0 50 --margins 0 50 100 \
      --with runs/distil_layouts_ft/s$s
  done
  # within 20 minutes: 4 futures, 7,000 layouts, two processes (each run alone on the 2 cores)
  for s in 90 91 92 93 94; do  # session 9: seeds 92-94
    python scripts/rollout_distil.py --seed $s --episodes 7000 --label-slots 8 --mc 4 --plan lt --workers 2 \
      --margins 0 25 50 100 --out runs/distil_layouts_lt_mc4/s$s
    python scripts/rollout_distil.py --out runs/distil_layouts_lt_mc4/s$s --evaluate 0 50 --margins 0 25
  done
  # session 9: the data curve of those runs (the same fit on the first N episodes of each)
  for s in 90 91 92 93 94; do
    r=runs/distil_layouts_lt_mc4/s$s
    for n in 1000 2000 4000 7000; do
      python scripts/rollout_distil.py --seed $s --episodes 0 --pool $r --fit-episodes $n --plan lt \
        --margins 0 --eval-episodes 2 --out $r/fit$n
      python scripts/rollout_distil.py --out $r/fit$n --evaluate 0 50 --margins 0
    done
  done
  python scripts/distil_curve.py runs/distil_layouts_lt_mc4/s9? --fits fit1000 fit2000 fit4000 fit7000 \
    --out docs/figures/distil_curve_paper --title "distilled LT head, paper scale (20-minute runs)"
  # LT distilled at env=large: the runs of the given seeds one after another (two processes each),
  # their evaluation on episodes 0-49, the data curve (refits on the first N episodes), the heads
  # at env=xlarge zero-shot, then docs/figures/distil_curve_large<SUFFIX> and distil_large_lt<SUFFIX>.
  #   large_lt DIR SUFFIX MC EPISODES "MARGINS" "FIT EPISODES" TITLE SEED...
  LARGE="M=10 N=90 K=10000 W=11200 l_over_q=4 T=50"
  large_lt() {
    local dir=$1 suffix=$2 mc=$3 eps=$4 margins=$5 fits=$6 title=$7 s n r
    shift 7
    for s in "$@"; do
      r=$dir/s$s
      python scripts/rollout_distil.py $LARGE --seed $s --plan lt --label-slots 8 --mc $mc --episodes $eps \
        --workers 2 --eval-episodes 10 --margins $margins --out $r
      python scripts/rollout_distil.py $LARGE --out $r --evaluate 0 50 --margins $margins
    done
    for s in "$@"; do
      r=$dir/s$s
      for n in $fits; do
        python scripts/rollout_distil.py $LARGE --seed $s --episodes 0 --pool $r --fit-episodes $n --plan lt \
          --margins 0 --eval-episodes 2 --out $r/fit$n
        python scripts/rollout_distil.py $LARGE --out $r/fit$n --evaluate 0 50 --margins 0
      done
      python scripts/rollout_distil.py --out $r --evaluate 0 10 --margins 0 --tag xlarge \
        M=30 N=270 K=50000 W=25000 l_over_q=4 T=50
    done
    python scripts/distil_curve.py "${@/#/$dir/s}" --fits $(printf 'fit%s ' $fits) \
      --out docs/figures/distil_curve_large$suffix --title "$title"
    python scripts/distil_table.py "${@/#/$dir/s}" --wide 0 50 > docs/figures/distil_large_lt$suffix.md
  }
  # session 9: the paper-scale recipe at env=large (4 futures, 480 episodes)
  large_lt runs/distil_large_lt "" 4 480 "0 5 10 25 50" "60 120 240 480" \
    "distilled LT head, env=large" 501 502 503
  # session 10: cheaper labels (2 futures, the faster planner batch), 1,600 episodes
  large_lt runs/distil_large_lt_mc2 _mc2 2 1600 "0 5 10 25" "200 400 800 1600" \
    "distilled LT head, env=large, 2 futures" 601 602 603
  # session 10: the paper-scale 20-minute recipe with 2 futures and 9,000 layouts (three seeds)
  for s in 95 96 97; do
    python scripts/rollout_distil.py --seed $s --episodes 9000 --label-slots 8 --mc 2 --plan lt --workers 2 \
      --margins 0 25 50 100 --out runs/distil_paper_lt_mc2/s$s
    python scripts/rollout_distil.py --out runs/distil_paper_lt_mc2/s$s --evaluate 0 50 --margins 0 25
  done
  python scripts/distil_table.py runs/distil_paper_lt_mc2/s9? --wide 0 50 > docs/figures/distil_paper_lt_mc2.md
  # session 11: the session-9 runs' data refitted as 5-member ensembles (the members fitted in two
  # processes; the same heads as the session-9 command with --members 5 added), evaluated at
  # margin 0; on seeds 92 and 93 also acting on the members' bounds (mean - kappa sd); on seed 92
  # ten members and label-noise weights (tau = 114 bit/J, the labels' median SE)
  for s in 90 91 92 93 94; do
    r=runs/distil_layouts_lt_mc4/s$s
    python scripts/rollout_distil.py --out $r --evaluate 0 50 --margins 0
    python scripts/rollout_distil.py --seed $s --episodes 0 --pool $r --plan lt --members 5 --workers 2 \
      --margins 0 25 50 100 --out $r/m5
    python scripts/rollout_distil.py --out $r/m5 --evaluate 0 50 --margins 0
  done
  for s in 92 93; do
    for k in 1 0.5 -0.5 -1; do
      python scripts/rollout_distil.py --out runs/distil_layouts_lt_mc4/s$s/m5 --evaluate 0 50 --margins 0 \
        --pessimism=$k
    done
  done
  r=runs/distil_layouts_lt_mc4/s92
  for v in "m10:--members 10" "w114:--se-weight 114" "m5w114:--members 5 --se-weight 114"; do
    python scripts/rollout_distil.py --seed 92 --episodes 0 --pool $r --plan lt ${v#*:} --workers 2 \
      --margins 0 --eval-episodes 2 --out $r/${v%%:*}
    python scripts/rollout_distil.py --out $r/${v%%:*} --evaluate 0 50 --margins 0
  done
  # the recipe with --members 5 as one command, on a fresh seed
  python scripts/rollout_distil.py --seed 98 --episodes 7000 --label-slots 8 --mc 4 --plan lt --members 5 \
    --workers 2 --margins 0 25 50 100 --out runs/distil_layouts_lt_mc4_m5/s98
  python scripts/rollout_distil.py --out runs/distil_layouts_lt_mc4_m5/s98 --evaluate 0 50 --margins 0
  # the five collections pooled (35,000 layouts), one network and five members
  for v in "m1:--members 1" "m5:--members 5"; do
    python scripts/rollout_distil.py --seed 95 --episodes 0 --pool runs/distil_layouts_lt_mc4/s9? --plan lt \
      ${v#*:} --workers 2 --margins 0 --eval-episodes 2 --out runs/distil_layouts_lt_mc4_pool5/${v%%:*}
    python scripts/rollout_distil.py --out runs/distil_layouts_lt_mc4_pool5/${v%%:*} --evaluate 0 50 --margins 0
  done
  python scripts/distil_table.py runs/distil_layouts_lt_mc4/s9?/m5 --wide 0 50 > docs/figures/distil_layouts_lt_mc4_m5.md
fi
if [[ $stage == all || $stage == tables ]]; then
  S=runs/sweeps
  python scripts/learning_curves.py --out docs/figures/learning_paper --title "paper scale (M=3, N=9, K=500)" \
    --series "deep RLDC best (aligned)=$S/cmp_paper_best/*" \
    --series "deep RLDC, paper rewards=$S/cmp_paper_dqn_paper/*" \
    --series "tabular, printed states=$S/cmp_paper_tabular/*state-printed*" \
    --series "tabular, local states=$S/cmp_paper_tabular/*state-local*" \
    --line "greedy=$S/cmp_paper_greedy/*"
  python scripts/learning_curves.py --out docs/figures/learning_large --title "env=large (M=10, N=90, K=10,000)" \
    --series "deep RLDC best (aligned)=$S/cmp_large_best/*" --line "greedy=$S/cmp_large_greedy/*"
  python scripts/learning_curves.py --out docs/figures/learning_xlarge --title "env=xlarge" \
    --series "deep RLDC best (aligned)=$S/cmp_xlarge_best/*" --line "greedy=$S/cmp_xlarge_greedy/*"
fi
