# An 800-episode fine-tune, in the trap world IV only, of a finished run of the shipped
# config (it did not help: Fig. 7 in IV went from 75 to 69-70 %). It must start from that
# run's networks, which the repo does not hold; make them first:
#   uav-companion train --config configs/shipped-fast-rdpg-city.yaml --out runs/shipped
#   uav-companion train --config configs/experiments/fast-rdpg-iv-finetune.yaml \
#       --init-from runs/shipped/checkpoint.pt --out runs/iv-finetune
base: ../shipped-fast-rdpg-city.yaml
episodes: 800
eval_every_episodes: 200
env: {world: IV}
