"""gear_rattle_analysis: the numerics of the gear rattle rig suite, with no ROS import.

Equations are numbered as in Ottewill, Neild, Wilson, J. Sound Vib. 321 (2009) 913-935
("the seed").  Modules:

``params``     rig parameters with units, validation (RigFileError)
``geometry``   eccentricity geometry and forcing: Eqs. 2-7, 23-24, 32-33, 36, 38-42
``theory``     H_crit, H_min, Fig. 9 regions, contact loss and closed-form amplitude (Eqs. 44-66)
``solver``     exact event-driven solver of Eq. 43 and its extensions
``motion``     the commanded drive motion (Eq. 1) and run/sweep schedules
``servo``      the PD servo law used by the pd_servo node and the simulated rig
``rig_sim``    the simulated rig's physics (truth model, with optional hidden effects)
``runset``     the gear-rattle-runset/1 interchange format
``maps``       contour maps of disconnection amplitude
``identify``   what the data alone say: eccentricity, tooth errors, drive tracking, free flight
``discrepancy``  the science loop of ``./rattle analyse``: baseline model, candidate causes, the decision
``plan``       the forcing plan (timeline of runs) and its JSON, shared by the nodes and the analysis
``topics``     the node suite's topic names and message types
``bag``        rosbag2 MCAP bags: writer, reader, info, recover (no ROS needed)
"""

__version__ = "0.1.0"
