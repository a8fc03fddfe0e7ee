"""Physical constants shared by every stage (one home for each)."""

G_M_S2 = 9.81
"""Gravitational acceleration (m/s^2): the paper's g, which turns amplitude and frequency
into Gamma = A omega^2 / g.  A lab's own value goes into ``[site] gravity_m_s2`` of its
run folders (the video's scale from free flight then uses it)."""
