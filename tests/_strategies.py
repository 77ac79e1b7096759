"""Hypothesis strategies shared by the controllers' property tests: King Louie arm states (6 joints, 10
bladders) well beyond the joint and pressure limits, previous commands outside the box, goals as fractions
of each actuated joint's range."""

from hypothesis import strategies as st

ARM_STATE_AND_GOAL = {
    "q": st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6),
    "v": st.lists(st.floats(-5.0, 5.0), min_size=6, max_size=6),
    "p": st.lists(st.floats(0.0, 172.4), min_size=10, max_size=10),
    "u_prev": st.lists(st.floats(-20.0, 140.0), min_size=10, max_size=10),
    "goal_frac": st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5),
}
