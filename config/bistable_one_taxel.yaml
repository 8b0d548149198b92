# One taxel on a bistable bias element (issue 5): stable lengths d_i0 -/+ 3 mm.
# Raise bias_free_length live (ros2 param set, or Twin.reconfigure) past ~19.3 mm
# and the spacer snaps to the other well; lower it again and it stays there.
dea_twin:
  ros__parameters:
    taxels: 1
    bias_model: bistable
    bias_stiffness: 1.0e5          # k_B [N/m], the stiffness in each well
    bistable_gap: 0.003            # half the distance between the wells [m]
    bias_free_length: 0.008        # centre between the wells [m]
    gravity: 0.0
