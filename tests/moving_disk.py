"""A moving, accelerating disk of varying radius for the barrier tests' central differences
(tests/test_barrier.py, tests/test_barrier_position.py)."""

from companion.control.barrier import ObstacleState


class MovingDisk:
    """c(t) = c0 + v0 t + ½ a t², b(t) = b0 + ḃ0 t + ½ b̈ t² (so ċ, c̈, ḃ, b̈ are exact at any t)."""

    def __init__(self, rng):
        self.c0 = rng.uniform(-2, 2, size=2)
        self.v0 = rng.uniform(-1, 1, size=2)
        self.a = rng.uniform(-1, 1, size=2)
        self.b0 = rng.uniform(0.5, 1.0)
        self.bd = rng.uniform(-0.1, 0.1)
        self.bdd = rng.uniform(-0.1, 0.1)

    def at(self, t):
        c = self.c0 + self.v0 * t + 0.5 * self.a * t * t
        v = self.v0 + self.a * t
        return ObstacleState("mover", tuple(c), tuple(v), tuple(self.a), self.b0 + self.bd * t + 0.5 * self.bdd * t * t,
                             self.bd + self.bdd * t, self.bdd)
