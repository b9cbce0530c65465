# Model prediction of the disconnection amplitude for the current forcing (seed Eqs. 38-48, 59-66).

# header.stamp: time of the prediction [s, ns].
std_msgs/Header header

# Name of the model that made the prediction (e.g. "seed_closed_form", "seed_ode", "extended") [text].
string model_name

# Identifier of the run the prediction is for [text].
string run_id

# Forcing amplitude eps the prediction is for [rad].
float64 eps_rad

# Forcing phase relative to the eccentricity sinusoid the prediction is for [rad].
float64 phase_rel_rad

# Predicted disconnection amplitude per forcing period [rad].
float64 predicted_amplitude_rad

# Non-dimensional amplitude H of the interface forcing (Eqs. 38-41) [1].
float64 interface_forcing_h

# Critical interface forcing amplitude H_crit above which contact is lost (Eqs. 46-48) [1].
float64 interface_forcing_h_crit

# Phase J of the interface forcing (Eqs. 38-41) [rad].
float64 interface_phase_j_rad
