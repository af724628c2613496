"""
Planning: the closed-loop reachable set, fixture placement and pose choice.

    reachable.py   configurations that close the loop within joint and cup limits
    plan.py        coverage, eq. 13, placement search, D-optimal poses, guidance
"""
