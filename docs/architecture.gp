# The processes of zerog and what flows between them: `gnuplot docs/architecture.gp` writes docs/architecture.png.
set terminal pngcairo size 1500,820 font "DejaVu Sans,12"
set output "docs/architecture.png"
unset border; unset tics; unset key
set xrange [0:108]; set yrange [0:62]
set margins 0,0,0,0

zmq = "#1f5fa8"; dds = "#b2282e"; file = "#666666"

# Boxes by role: training (blue-grey), files (grey), ground (sand), platform (green-grey).
set style rect fs solid 1.0 border lc rgb "#333333" lw 1.5
set object 1 rect from 14,38 to 36,54 fc rgb "#dde6f0"
set object 2 rect from 14,6 to 36,22 fc rgb "#dde6f0"
set object 3 rect from 46,34 to 64,44 fc rgb "#eeeeee"
set object 4 rect from 46,19 to 64,28 fc rgb "#f3ead6"
set object 5 rect from 46,3 to 64,11 fc rgb "#f3ead6"
set object 6 rect from 76,25 to 104,43 fc rgb "#dcebdc"
set object 7 rect from 76,3 to 104,14 fc rgb "#dcebdc"

set label 1 "{/:Bold zerog-learner}\nPPO with adaptive KL,\nevaluation, best policy\nROUTER, bound tcp://*:5555" at 25,46 center
set label 2 "{/:Bold zerog-worker} × N\nsimulated platform, PWPF,\nestimator, MPC reference\nDEALER, connected" at 25,14 center
set label 3 "{/:Bold run folder}\npolicy.pb, checkpoint.pb,\nmetrics.csv, reward.png" at 55,39 center
set label 4 "{/:Bold zerog push} (ground)\nverifies, publishes,\nwaits for the answer" at 55,23.5 center
set label 5 "{/:Bold ground station}\nreads the telemetry" at 55,7 center
set label 6 "{/:Bold zerog-edge} (on the platform)\nestimator and nozzle monitor,\npolicy every 0.1 s,\nPWPF at 1 kHz, safety stop" at 90,34 center
set label 7 "{/:Bold motion capture and valves}\n(or zerog-platform-sim,\nthe simulated platform)" at 90,8.5 center
set label 8 "cluster (Slurm, or one machine)" at 25,57 center

set style arrow 1 head filled size 1.2,20 lw 2.5 lc rgb zmq
set style arrow 2 head filled size 1.2,20 lw 2.5 lc rgb dds
set style arrow 3 head filled size 1.2,20 lw 2 lc rgb file dt 2
set style arrow 4 head filled size 1.2,20 lw 2 lc rgb dds dt 3

# ZeroMQ: one frame, one Envelope of protos/distributed.proto.
set arrow 1 from 20,38 to 20,22 as 1
set arrow 2 from 30,22 to 30,38 as 1
set label 10 "Welcome,\nPolicyUpdate,\nAssignment" at 19,30 right tc rgb zmq font ",11"
set label 11 "Hello,\nTrajectory,\nDecline,\nHeartbeat" at 31,30 left tc rgb zmq font ",11"

# Files.
set arrow 3 from 36,40 to 46,40 as 3
set arrow 4 from 55,34 to 55,28 as 3
set label 12 "writes" at 41,41.5 center tc rgb file font ",11"
set label 13 "policy.pb" at 56,31 left tc rgb file font ",11"

# Cyclone DDS topics (protos/edge_topics.idl).
set arrow 5 from 64,26 to 76,32 as 2
set arrow 6 from 76,28 to 64,22 as 2
set label 14 "zerog\\_policy" at 69.5,31 center tc rgb dds rotate by 25 font ",11"
set label 15 "zerog\\_policy\\_status" at 70.5,22.3 center tc rgb dds rotate by 25 font ",11"
set arrow 7 from 80,25 to 64,7 as 2
set label 16 "zerog\\_telemetry, odometry" at 70.3,17.5 center tc rgb dds rotate by 47 font ",11"
set arrow 8 from 84,14 to 84,25 as 2
set arrow 9 from 97,25 to 97,14 as 2
set label 17 "zerog\\_pose or the lab's\nPoseStamped (ROS 2),\nzerog\\_clock (lockstep)" at 85,19.5 left tc rgb dds font ",10"
set label 18 "zerog\\_valves,\nthe lab's\nbyte array" at 98,19.5 left tc rgb dds font ",10"
set arrow 10 from 36,52 to 76,43 as 4
set label 19 "zerog\\_policy, at the end of training (zerog-learner --publish-domain)" at 58,51 center tc rgb dds font ",11" rotate by -12

set label 20 "blue: ZeroMQ (protos/distributed.proto)     red: Cyclone DDS (protos/edge\\_topics.idl; the lab's ROS 2 topics, protos/ros2\\_messages.idl)     grey: files" at 54,0.9 center font ",11"
plot NaN
