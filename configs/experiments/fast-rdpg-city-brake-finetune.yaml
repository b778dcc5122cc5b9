# A fine-tune of the shipped actor (policy/shipped/fast-rdpg-city.npz) with collision
# prevention in the loop (fdm.collision, the default CP_* values; the fused kinematic step),
# so that it learns to turn when the limiter slows it (issue 14). The critic starts fresh
# (the shipped file holds the actor only): a low actor rate and delayed actor updates keep
# the actor near the shipped one while the critic learns. Start it from a checkpoint made of
# the shipped actor (docs/experiments/2026-12-17-brake-in-the-loop.md has the script):
#   uav-companion train --config configs/experiments/fast-rdpg-city-brake-finetune.yaml \
#       --init-from runs/shipped-init/checkpoint.pt --out runs/brake-finetune
base: ../shipped-fast-rdpg-city.yaml
episodes: 600
eval_every_episodes: 150
checkpoint_every_episodes: 50
learner: {lr_actor: 5.0e-5, actor_delay: 2}
env:
  collision: {enabled: true}
