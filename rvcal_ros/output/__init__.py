"""
What a calibration gives a person or another program.

    result.py    the result file (YAML) and the paper's Table 3 summary
    report.py    the report figure (residuals, coverage, correlations, predicted error)
    markers.py   the live picture as visualization_msgs/Marker-shaped data (the
                 instruments draw themselves with measurement/markers.py)
"""
