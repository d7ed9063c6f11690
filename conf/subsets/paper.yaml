# The paper's evaluation subsets (section V) as filter expressions over the here* columns
# (pandas eval syntax). A NaN distance means "none within 250 m" and reads as infinitely far.
# Add your own file beside this one, e.g. stopped near a light:
#   red_light_stop: "hereSignal < 50 and canSpeed < 1"
S: "True"
A: "(hereSignal < 40 or herePedestrian < 40) and hereSpeedLimit <= 50"
B: "hereCurvature > 0.01 and hereSpeedLimit == 80 and hereIntersection > 100"
C: "hereIntersection < 20"
