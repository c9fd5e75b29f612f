"""The simulated world, by job:

- ``sim_eval.tasks``: one module per task (everything about it) and the registry;
- ``sim_eval.world``: what both sides share: the MJCF builder, textures, the human hand model;
- ``sim_eval.recorder``: the scripted demonstrator recorded like Aria glasses + MPS (``egozero record``),
  and the expert labels;
- ``sim_eval.robot``: the Franka evaluator (scene, IK, control, actors, rollout, oracle, perception,
  ``egozero eval`` / ``egozero table``). It never imports the recorder's internals.
"""
