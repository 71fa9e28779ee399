#!/usr/bin/env bash
# Re-runs every `uavlink eval` behind results/*_eval.json from the training runs under runs/ (the
# `uavlink train` commands are in results/README.md), the two reference rows, and the std figure;
# then prints the table. A run that is not on this machine is skipped with a note; its committed
# JSON stays as it is.
#   bash results/evals.sh            # from the repository root, in the venv
set -u
cd "$(dirname "$0")/.."

ev() {  # ev CHECKPOINT OUT.json [extra eval args]
    local ckpt=$1 out=$2; shift 2
    if [[ ! -f $ckpt ]]; then echo "skip (no $ckpt): $out" >&2; return 0; fi
    uavlink eval "$ckpt" --episodes 50 --no-progress --out "results/$out" "$@" > /dev/null || exit 1
    echo "wrote results/$out" >&2
}

# 5x10 RC+PO: ours (the preset: difference rewards), 3 seeds; ours with the team reward (the preset until
# the seventh session, lr 5e-3), 3 seeds; ours with lr 2e-3 and the team reward (the first default), 2 seeds
for s in 1 2 3; do
    ev runs/sweeps/ours_difference_confirm/runs/ours_s$s/checkpoints/latest.pt ours_diff_5x10_rc_po_s${s}_eval.json
    ev runs/final/ours_lr005_5x10_rc_po_s$s/checkpoints/latest.pt ours_5x10_rc_po_s${s}_eval.json
done
for s in 1 2; do
    ev runs/i9/ours_s$s/checkpoints/latest.pt ours_lr002_5x10_rc_po_s${s}_eval.json
done
# two variants of ours, seed 1: K = 2 rounds, and a larger entropy bonus now that the std is bounded
ev runs/final/ours_k2_5x10_rc_po_s1/checkpoints/latest.pt    ours_k2_5x10_rc_po_s1_eval.json
ev runs/final/ours_ent03_5x10_rc_po_s1/checkpoints/latest.pt ours_ent03_5x10_rc_po_s1_eval.json
# baselines at their preset defaults (not screened yet), seed 1
for m in mappo nocomm meanpool; do
    ev runs/final/${m}_5x10_rc_po_s1/checkpoints/latest.pt ${m}_5x10_rc_po_s1_eval.json
done
ev runs/final/central_5x10_uc_fo_s1/checkpoints/latest.pt central_5x10_uc_fo_s1_eval.json   # sees everything
# the reference rows of the centralized baseline's own setting (UC+FO; greedy then senses every node)
uavlink eval --reference greedy --num-uavs 5 --num-nodes 10 --comm uc --obs fo --no-progress \
    --out results/greedy_5x10_uc_fo_eval.json > /dev/null && echo "wrote results/greedy_5x10_uc_fo_eval.json" >&2
# an eval-time ablation: the committed actor (seed 1) with every link down, and the team-reward one
ev results/ours_5x10_rc_po.pt ours_5x10_rc_po_s1_nomsg_eval.json --no-messages
ev results/ours_team_5x10_rc_po.pt ours_team_5x10_rc_po_s1_nomsg_eval.json --no-messages
# the reference controllers on the same episodes and bound
uavlink eval --reference greedy --num-uavs 5 --num-nodes 10 --comm rc --obs po --no-progress \
    --out results/greedy_5x10_rc_po_eval.json > /dev/null && echo "wrote results/greedy_5x10_rc_po_eval.json" >&2
uavlink eval --reference replanner --num-uavs 5 --num-nodes 10 --comm rc --obs po --no-progress \
    --out results/replanner_5x10_eval.json > /dev/null && echo "wrote results/replanner_5x10_eval.json" >&2

# the pre-tanh action std before (results/v1, the first version) and after the bound
uavlink plot-curves results/v1/ours_5x10_rc_po_s{1,2,3}_progress.csv results/ours_5x10_rc_po_s{1,2,3}_progress.csv \
    --label "before: unbounded log-std (v1)" --label "before: unbounded log-std (v1)" --label "before: unbounded log-std (v1)" \
    --label "after: bounded log-std (ours)" --label "after: bounded log-std (ours)" --label "after: bounded log-std (ours)" \
    --metric charts/action_std --title "pre-tanh action std, 5x10 RC+PO" --out results/std_before_after.png
uavlink plot-curves results/ours_5x10_rc_po_s{1,2,3}_progress.csv results/ours_lr002_5x10_rc_po_s{1,2}_progress.csv \
    results/mappo_5x10_rc_po_s1_progress.csv \
    --label ours --label ours --label ours --label "ours, lr 2e-3" --label "ours, lr 2e-3" --label mappo \
    --hline "greedy heuristic=$(python -c 'import json; print(json.load(open("results/greedy_5x10_rc_po_eval.json"))["coverage_mean"])')" \
    --hline "re-planner=$(python -c 'import json; print(json.load(open("results/replanner_5x10_eval.json"))["coverage_mean"])')" \
    --title "episode coverage (stochastic policy, training envs), 5x10 RC+PO" --out results/curves_5x10_rc_po.png

uavlink table results/*_eval.json
