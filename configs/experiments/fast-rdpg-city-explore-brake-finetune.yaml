# A fine-tune of the shipped actor (policy/shipped/fast-rdpg-city.npz) with the onboard-map
# carrot (obs_goal: explore, fdm.mapping) and collision prevention (fdm.collision, the
# default CP_* values) in the loop: what missions fly (issues 13, 14). The shipped file holds
# the actor only, so the critic starts fresh and learns the shipped actor's values alone for
# the first 2000 updates (~170 episodes) before the actor moves, then at a low rate with
# delayed actor updates. (The 2026-12-17 fine-tune without the frozen start fell to 67 % in
# its first 150 episodes: docs/experiments/2026-12-17-brake-in-the-loop.md.)
#   uav-companion train --config configs/experiments/fast-rdpg-city-explore-brake-finetune.yaml \
#       --init-from fast-rdpg-city --out runs/explore-brake-finetune
base: ../shipped-fast-rdpg-city.yaml
episodes: 400
eval_every_episodes: 100
checkpoint_every_episodes: 25
learner: {lr_actor: 3.0e-5, actor_delay: 2, actor_frozen_updates: 2000}
env:
  obs_goal: explore
  collision: {enabled: true}
