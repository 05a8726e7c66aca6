# The embedded default: the simulated cell. `make demo` and `python -m handover run` use it.
# Every key not given here takes its schema default; config/lab.yaml lists them all with units.
run:
  trials: 1
  out_dir: runs
  seed: 0
cameras:
  type: scripted          # blank frames from two camera threads; the scene is scripted
  views:
    - {name: left, width: 320, height: 240, fps: 30.0}
    - {name: right, width: 320, height: 240, fps: 30.0}
perception:
  type: scripted          # ground truth of the scripted person, per frame
robot:
  type: sim               # the kinematic UR5 from its DH parameters
  model: ur5
gripper:
  type: sim
scripted:
  behaviour: hold
