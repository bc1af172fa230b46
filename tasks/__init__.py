"""The simulated world and the tasks (``forcelfd.tasks``): MuJoCo UR5 with a wrist F/T sensor
and a compliant mount (:mod:`.world`), the sensor model (:mod:`.sensor_model`), ball-in-box
(:mod:`.ball_in_box`) and pouring (:mod:`.pouring`), the scripted teachers (:mod:`.teacher`)
and the baseline controllers (:mod:`.controllers`).  See tasks/README.md.

Nothing is imported here, so ``import forcelfd.tasks`` stays cheap; import the submodules.
"""
