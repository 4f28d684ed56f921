# The one-camera cell: the paper's single overhead Kinect v1 (`camera`, 1 m off the base along
# -y, 3.45 m up), without the default cell's other four cameras and without fences. It sees
# heads only on the -y side of the table (`barrierless coverage --scenario one_camera`), so
# `simulate` refuses it unless it runs as an experiment (--scenario_text "{coverage:
# {allow_blind_regions: true}}"; every report then says so first). It is the cell of the paper's
# experiments (`barrierless evaluate zones --scenario one_camera`, `evaluate timing --scenario
# one_camera`), of the detector's training frames and of the one-camera chain (SORT in the
# image). fenced_cell.yaml closes its blind sides with fences.
cameras: []
perception: rendered
duration: 12.0
