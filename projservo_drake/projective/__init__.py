"""The paper's mathematics in projective space, as pure numpy/scipy/OpenCV functions.

One module per idea of Ruf & Horaud (ECCV 2000): ``stereo`` (fundamental matrix,
projective cameras, oriented triangulation), ``lie`` (closed-form exponentials and
logarithms, fusion of rotations), ``kinematics`` (product of exponentials, operators
at Q, Jacobians), and the mechanisms, partition, visibility, trajectory and
identification built on them. Nothing here imports Drake; submodules are imported
explicitly (``from projservo_drake.projective.lie import rotation_exp``). Shapes are
fixed by ``CONTRACT.md`` in this directory.
"""
