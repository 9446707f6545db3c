"""Point clouds of the manipulator's ToF camera: detection and localisation of stations and people
(detector.py: `detect`, `Detector`, `Detection`), station models from the cell file (models.py), the
three identification methods (methods.py) and the check of their fits on the camera's rays (rays.py), people tracked over frames (humans.py), PCD/PLY files
(files.py), scores against ground truth (scoring.py)."""
