# The embedded default: the simulated cell (MuJoCo). `make demo` and `python -m handover run` use it.
# Every key not given here takes its schema default; config/lab.yaml lists them all with units.
# A lighter cell without physics or rendering: --set cameras.type=scripted --set perception.type=scripted
run:
  trials: 1
  out_dir: runs
  seed: 0
cameras:
  type: sim               # two rendered cameras on tripods either side of the arm
  views:
    - {name: left, width: 640, height: 480, fps: 30.0}
    - {name: right, width: 640, height: 480, fps: 30.0}
perception:
  type: sim               # ground-truth masks and wrist pose; reconstruction and grasps are the real chain
  reconstruction:
    type: visual_hull
robot:
  type: sim               # the UR5 from its DH parameters
  model: ur5
gripper:
  type: sim
sim:
  object: red_cup           # delivered in every empty-hold configuration of the full benchmark runs
  location: 1               # index into sim.locations_m (0-based): handover location 2, in front of the arm
  style: hold
