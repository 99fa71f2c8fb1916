"""Stage 8, control: run a task-space policy on a robot at a fixed rate, supervised.

``robot`` holds the interface (:class:`~lyapunov_policy.control.robot.Robot`, its
:class:`~lyapunov_policy.control.robot.JointState`) and the dry-run robot; one module per
back end: ``mujoco_robot`` (MuJoCo with dynamics), ``pybullet_robot``, ``meca500`` (a real
Meca500 through mecademicpy, ``robot`` extra). ``loop`` is the fixed-rate control loop
(:func:`~lyapunov_policy.control.loop.run_policy`), ``supervisor`` the safety supervisor that
stops the robot and says why. docs/robot.md is the guide.
"""
