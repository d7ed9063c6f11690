# @package model.net.control
# Control (paper IV-A.5): a steering head and a speed head, each FC 64-64-32 and a linear
# output of `horizon` values (the drivelet t+1..t+3 s). A partial: DrivingModel builds it
# for the summed width of the latents it has.
_target_: semdrive.models.control.ControlHeads
_partial_: true
hidden: [64, 64, 32]
horizon: 3
