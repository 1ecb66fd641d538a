# Points from a CSV file (t in s, angles in rad), joined by a clamped cubic
# spline: at rest at the first and last point, continuous acceleration between.
# A relative path is read from this file's directory.
type: table
file: table_example.csv
