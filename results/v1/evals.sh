#!/usr/bin/env bash
# Re-runs every `uavlink eval` behind results/*_eval.json from the training runs under runs/
# (the `uavlink train` commands are in results/README.md), then prints the table.
# A run that is not on this machine is skipped with a note; its committed JSON stays as it is.
#   bash results/evals.sh            # from the repository root, in the venv
set -u
cd "$(dirname "$0")/../.."

ev() {  # ev CHECKPOINT OUT.json [extra eval args]
    local ckpt=$1 out=$2; shift 2
    if [[ ! -f $ckpt ]]; then echo "skip (no $ckpt): $out" >&2; return 0; fi
    uavlink eval "$ckpt" --episodes 50 --out "results/v1/$out" "$@" > /dev/null || exit 1
    echo "wrote results/v1/$out" >&2
}

# 5x10 RC+PO, the headline: ours (the preset's defaults) and mappo, 3 seeds each
for s in 1 2 3; do
    ev runs/ours_5x10_rc_po_s$s/checkpoints/latest.pt ours_5x10_rc_po_s${s}_eval.json
    ev runs/mappo_5x10_rc_po_s$s/checkpoints/latest.pt     mappo_5x10_rc_po_s${s}_eval.json
done
# tuning variants (their overrides label the table rows)
ev runs/ours_ent003_5x10_rc_po_s1/checkpoints/latest.pt ours_ent003_5x10_rc_po_s1_eval.json
ev runs/ours_ent003_5x10_rc_po_s2/checkpoints/latest.pt ours_ent003_5x10_rc_po_s2_eval.json
ev runs/ours_ent03_5x10_rc_po_s1/checkpoints/latest.pt   ours_ent03_5x10_rc_po_s1_eval.json
ev runs/ours_v1_ent0_5x10_rc_po_s1/checkpoints/latest.pt ours_v1_ent0_5x10_rc_po_eval.json
ev runs/ours_k2_5x10_rc_po_s1/checkpoints/latest.pt      ours_k2_5x10_rc_po_s1_eval.json
ev runs/ours_env128_5x10_rc_po_s1/checkpoints/latest.pt  ours_env128_5x10_rc_po_s1_eval.json
ev runs/ours_ep4_5x10_rc_po_s1/checkpoints/latest.pt     ours_ep4_5x10_rc_po_s1_eval.json
ev runs/ours_env128_4m_5x10_rc_po_s1/checkpoints/latest.pt ours_env128_4m_5x10_rc_po_s1_eval.json
# ablations and the centralized baseline
ev runs/ours_ent003_5x10_rc_po_s1/checkpoints/step_001024000.pt ours_ent003_1024k_5x10_rc_po_s1_eval.json
ev runs/nocomm_5x10_rc_po_s1/checkpoints/latest.pt       nocomm_5x10_rc_po_eval.json
ev runs/meanpool_5x10_rc_po_s1/checkpoints/latest.pt     meanpool_5x10_rc_po_eval.json
ev runs/nocomm_2m_5x10_rc_po_s1/checkpoints/latest.pt    nocomm_2m_5x10_rc_po_s1_eval.json
ev runs/meanpool_2m_5x10_rc_po_s1/checkpoints/latest.pt  meanpool_2m_5x10_rc_po_s1_eval.json
ev runs/central_5x10_fo_s1/checkpoints/latest.pt         central_5x10_fo_s1_eval.json
# other settings of the paper's table
ev runs/ours_5x10_uc_fo_s1/checkpoints/latest.pt         ours_5x10_uc_fo_s1_eval.json
ev runs/ours_3x6_rc_po_s1/checkpoints/latest.pt          ours_3x6_rc_po_s1_eval.json
ev runs/ours_ent003_5x10_uc_fo_s1/checkpoints/latest.pt  ours_ent003_5x10_uc_fo_s1_eval.json
ev runs/ours_ent003_3x6_rc_po_s1/checkpoints/latest.pt   ours_ent003_3x6_rc_po_s1_eval.json
# an eval-time ablation: the committed actor with every link down
ev results/v1/ours_5x10_rc_po_v1.pt ours_5x10_rc_po_s1_nomsg_eval.json --no-messages
# zero-shot transfer of the committed 5x10 actor
ev results/v1/ours_5x10_rc_po_v1.pt ours_transfer_3x6_rc_po_eval.json --num-uavs 3 --num-nodes 6
ev results/v1/ours_5x10_rc_po_v1.pt ours_transfer_4x8_rc_po_eval.json --num-uavs 4 --num-nodes 8

uavlink table results/v1/*_eval.json
