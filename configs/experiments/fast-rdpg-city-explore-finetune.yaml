# A fine-tune of the shipped actor (policy/shipped/fast-rdpg-city.npz) with the onboard-map
# carrot in the loop (obs_goal: explore, fdm.mapping) and without collision prevention: the
# carrot-only counterpart of fast-rdpg-city-explore-brake-finetune.yaml (whose actor fell
# to strays once released), with the same frozen start: a fresh critic learns the shipped
# actor's values alone for the first 2000 updates, then the actor moves at a low rate with
# delayed updates (issue 13). Results: docs/experiments/2026-12-25-actors-trained-with-the-carrot.md.
#   uav-companion train --config configs/experiments/fast-rdpg-city-explore-finetune.yaml \
#       --init-from fast-rdpg-city --out runs/explore-finetune
base: ../shipped-fast-rdpg-city.yaml
episodes: 800
eval_every_episodes: 100
checkpoint_every_episodes: 25
learner: {lr_actor: 3.0e-5, actor_delay: 2, actor_frozen_updates: 2000}
env:
  obs_goal: explore
  collision: {enabled: false}
