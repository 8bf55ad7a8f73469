# The Panda of configs/panda.yaml on MuJoCo with the robot's real limits: the URDF's efforts
# (87 N·m on joints 1-4, 12 N·m on 5-7) clip every commanded torque, and the joint ranges are
# MuJoCo constraints. Does ARNAC's lead over CTC, PD and NNBC survive? results.md reports the
# saturation (fraction of samples at the limit) per controller and joint, and the first exit
# from each joint's range. Pretraining is panda.yaml's (ACROA only, the same seeds, so the same
# networks); only the plant the controllers are deployed on differs.
extends: panda.yaml

pretrain:
  methods: [acroa]

plant:
  engine: mujoco
  friction: sgn
  torque_limits: urdf
  joint_limits: true
