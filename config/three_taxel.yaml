# The paper's nominal three-taxel scene (MODEL.md section 6), as a ROS 2
# parameters file: `dea-twin run config/three_taxel.yaml` or
# `ros2 run dea_twin twin_node --ros-args --params-file config/three_taxel.yaml`.
# A scalar applies to every taxel (or junction); a list gives one value each.
dea_twin:
  ros__parameters:
    taxels: 3                      # N
    prestretch: 0.01               # d [m]
    bias_anchor_depth: 0.01        # w [m]
    spacer_radius: 0.0025          # r_i [m]
    de_length: 0.01                # l_DE0,i [m]
    silicone_length: 0.01          # l_S0,i [m]
    de_stiffness: 19600.0          # k_DE,i [N/m]
    silicone_stiffness: 19600.0    # k_S,i [N/m]
    bias_stiffness: 1.0e7          # k_B,i [N/m]
    bias_free_length: 0.02         # d_i0 [m]
    frame_stiffness: 0.0           # k_F,i [N/m], N - 1 junctions
    de_mass: 1.18e-5               # m_DE,i [kg], per DE segment
    silicone_mass: 2.8e-5          # m_S,i [kg], per silicone segment
    spacer_mass: 0.01              # m_RF,i [kg]
    gravity: 9.81                  # g [m/s^2]; 0 drops every gravity term
    activation_drop: 0.2           # s
    full_activation_voltage: 4000.0  # V_full [V]
    max_voltage: 5000.0            # commands above this are refused
    relative_permittivity: 2.8     # eps_r
    de_thickness: 5.0e-5           # z0 [m]
