"""The simulated world: MuJoCo tasks, a scripted human demonstrator recorded like Aria glasses + MPS,
and (later) the Franka evaluator."""
