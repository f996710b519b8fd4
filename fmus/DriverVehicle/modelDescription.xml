<?xml version="1.0" encoding="UTF-8"?>
<!-- DriverVehicle: a driver (feed-forward + PI) following a driving cycle with a longitudinal vehicle
     model (road load f0 + f1 v + f2 v^2 + m g sin(atan(grade)), rotating inertia, force and power limits, brake limit).
     Set driver_enable = false to release both pedals (coast-down). See README.md for the equations.
     This file is the one list of the variables: dynotools/fmu/description.py renders the FMI 3.0 model
     description and documentation/index.html from it. Never renumber a value reference. -->
<fmiModelDescription
  fmiVersion="2.0"
  modelName="DriverVehicle"
  guid="{8c4e810f-3df3-4a00-8276-176fa3c9d7e1}"
  description="Driver and longitudinal vehicle for chassis-dynamometer cycle feasibility checks"
  generationTool="dynotools"
  version="1.0"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">

  <CoSimulation
    modelIdentifier="DriverVehicle"
    canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false"
    maxOutputDerivativeOrder="0"
    canRunAsynchronuously="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="true"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="model.c"/>
      <File name="physics.c"/>
      <File name="cosimulation.c"/>
      <File name="fmi2Functions.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/><DisplayUnit name="km/h" factor="3.6"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="kg"><BaseUnit kg="1"/></Unit>
    <Unit name="N"><BaseUnit kg="1" m="1" s="-2"/></Unit>
    <Unit name="W"><BaseUnit kg="1" m="2" s="-3"/></Unit>
    <Unit name="J"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="kg/s"><BaseUnit kg="1" s="-1"/></Unit>
    <Unit name="kg/m"><BaseUnit kg="1" m="-1"/></Unit>
    <Unit name="1/s"><BaseUnit s="-1"/></Unit>
  </UnitDefinitions>

  <LogCategories>
    <Category name="logStatusError" description="Errors: bad parameters or inputs, calls in the wrong state"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.01"/>

  <ModelVariables>
    <!-- 1 --><ScalarVariable name="v_ref" valueReference="1" causality="input" variability="continuous" description="Target speed of the cycle">
      <Real unit="m/s" displayUnit="km/h" start="0" min="0"/>
    </ScalarVariable>
    <!-- 2 --><ScalarVariable name="a_ref" valueReference="2" causality="input" variability="continuous" description="Target acceleration of the cycle (driver feed-forward; extrapolates v_ref inside a step)">
      <Real unit="m/s2" start="0" min="-100" max="100"/>
    </ScalarVariable>
    <!-- 3 --><ScalarVariable name="driver_enable" valueReference="3" causality="input" variability="discrete" description="true: the driver works the pedals; false: both pedals released, the vehicle coasts">
      <Boolean start="true"/>
    </ScalarVariable>
    <!-- 4 --><ScalarVariable name="v" valueReference="10" causality="output" variability="continuous" initial="calculated" description="Vehicle speed at the end of the step (never negative)">
      <Real unit="m/s" displayUnit="km/h" min="0"/>
    </ScalarVariable>
    <!-- 5 --><ScalarVariable name="a" valueReference="11" causality="output" variability="continuous" initial="calculated" description="Mean acceleration over the last step">
      <Real unit="m/s2"/>
    </ScalarVariable>
    <!-- 6 --><ScalarVariable name="s" valueReference="12" causality="output" variability="continuous" initial="calculated" description="Distance driven since the start">
      <Real unit="m" min="0"/>
    </ScalarVariable>
    <!-- 7 --><ScalarVariable name="F_wheel" valueReference="13" causality="output" variability="continuous" initial="calculated" description="Mean wheel force over the last step: tractive minus brake force (0 when held at standstill)">
      <Real unit="N"/>
    </ScalarVariable>
    <!-- 8 --><ScalarVariable name="P_wheel" valueReference="14" causality="output" variability="continuous" initial="calculated" description="Mean wheel power over the last step (F_wheel v)">
      <Real unit="W"/>
    </ScalarVariable>
    <!-- 9 --><ScalarVariable name="pedal_acc" valueReference="15" causality="output" variability="continuous" initial="calculated" description="Mean accelerator pedal over the last step, 0..1 of the available tractive force">
      <Real min="0" max="1"/>
    </ScalarVariable>
    <!-- 10 --><ScalarVariable name="pedal_brake" valueReference="16" causality="output" variability="continuous" initial="calculated" description="Mean brake pedal over the last step, 0..1 of max_brake_force_n">
      <Real min="0" max="1"/>
    </ScalarVariable>
    <!-- 11 --><ScalarVariable name="F_road" valueReference="17" causality="output" variability="continuous" initial="calculated" description="Road load f0 + f1 v + f2 v^2 at the current speed (0 at standstill)">
      <Real unit="N"/>
    </ScalarVariable>
    <!-- 12 --><ScalarVariable name="F_available" valueReference="18" causality="output" variability="continuous" initial="calculated" description="Tractive force the powertrain can deliver at the current speed: min(F_max, P_max / v)">
      <Real unit="N" min="0"/>
    </ScalarVariable>
    <!-- 13 --><ScalarVariable name="limit_power" valueReference="19" causality="output" variability="continuous" initial="calculated" description="Fraction of the last step in which the driver asked for more than the power limit">
      <Real min="0" max="1"/>
    </ScalarVariable>
    <!-- 14 --><ScalarVariable name="limit_force" valueReference="20" causality="output" variability="continuous" initial="calculated" description="Fraction of the last step in which the driver asked for more than the tractive force limit">
      <Real min="0" max="1"/>
    </ScalarVariable>
    <!-- 15 --><ScalarVariable name="limit_brake" valueReference="21" causality="output" variability="continuous" initial="calculated" description="Fraction of the last step in which the driver asked for more than the brake force limit">
      <Real min="0" max="1"/>
    </ScalarVariable>
    <!-- 16 --><ScalarVariable name="E_traction" valueReference="22" causality="output" variability="continuous" initial="calculated" description="Wheel energy delivered by the powertrain since the start">
      <Real unit="J" min="0"/>
    </ScalarVariable>
    <!-- 17 --><ScalarVariable name="E_brake" valueReference="23" causality="output" variability="continuous" initial="calculated" description="Energy dissipated by the brakes since the start">
      <Real unit="J" min="0"/>
    </ScalarVariable>
    <!-- 18 --><ScalarVariable name="mass_kg" valueReference="100" causality="parameter" variability="fixed" initial="exact" description="Test mass m (m_eff = rotating_inertia_factor m)">
      <Real unit="kg" start="1600" min="0" max="1e+06"/>
    </ScalarVariable>
    <!-- 19 --><ScalarVariable name="rotating_inertia_factor" valueReference="101" causality="parameter" variability="fixed" initial="exact" description="Effective mass / test mass (rotating inertia of wheels and driveline), >= 1">
      <Real start="1" min="1" max="10"/>
    </ScalarVariable>
    <!-- 20 --><ScalarVariable name="f0_n" valueReference="102" causality="parameter" variability="fixed" initial="exact" description="Road load constant term f0">
      <Real unit="N" start="204.048" min="0" max="1e+06"/>
    </ScalarVariable>
    <!-- 21 --><ScalarVariable name="f1_n_per_mps" valueReference="103" causality="parameter" variability="fixed" initial="exact" description="Road load linear term f1">
      <Real unit="kg/s" start="0" min="0" max="1e+06"/>
    </ScalarVariable>
    <!-- 22 --><ScalarVariable name="f2_n_per_mps2" valueReference="104" causality="parameter" variability="fixed" initial="exact" description="Road load quadratic term f2">
      <Real unit="kg/m" start="0.5547" min="0" max="1e+06"/>
    </ScalarVariable>
    <!-- 23 --><ScalarVariable name="max_tractive_force_n" valueReference="105" causality="parameter" variability="fixed" initial="exact" description="Largest tractive force at the wheels">
      <Real unit="N" start="6000" min="0" max="1e+08"/>
    </ScalarVariable>
    <!-- 24 --><ScalarVariable name="max_power_w" valueReference="106" causality="parameter" variability="fixed" initial="exact" description="Largest wheel power (rated power)">
      <Real unit="W" start="120000" min="0" max="1e+09"/>
    </ScalarVariable>
    <!-- 25 --><ScalarVariable name="max_brake_force_n" valueReference="107" causality="parameter" variability="fixed" initial="exact" description="Brake force at full brake pedal">
      <Real unit="N" start="16000" min="0" max="1e+08"/>
    </ScalarVariable>
    <!-- 26 --><ScalarVariable name="v_start_mps" valueReference="108" causality="parameter" variability="fixed" initial="exact" description="Speed at the start">
      <Real unit="m/s" start="0" min="0" max="200"/>
    </ScalarVariable>
    <!-- 27 --><ScalarVariable name="substep_s" valueReference="109" causality="parameter" variability="fixed" initial="exact" description="Fixed internal integration step (each communication step is split into equal substeps no longer than this)">
      <Real unit="s" start="0.001" min="0" max="0.1"/>
    </ScalarVariable>
    <!-- 28 --><ScalarVariable name="driver_tau_s" valueReference="110" causality="parameter" variability="fixed" initial="exact" description="Driver speed-loop time constant: K_p = m_eff / driver_tau_s">
      <Real unit="s" start="0.5" min="0" max="1000"/>
    </ScalarVariable>
    <!-- 29 --><ScalarVariable name="driver_ti_s" valueReference="111" causality="parameter" variability="fixed" initial="exact" description="Driver integral time: K_i = K_p / driver_ti_s">
      <Real unit="s" start="4" min="0" max="1e+06"/>
    </ScalarVariable>
    <!-- 30 --><ScalarVariable name="driver_ff_gain" valueReference="112" causality="parameter" variability="fixed" initial="exact" description="Weight of the driver's feed-forward m_eff a_ref + F_road(v_ref), 0..2">
      <Real start="1" min="0" max="2"/>
    </ScalarVariable>
    <!-- 31 --><ScalarVariable name="brake_hold_fraction" valueReference="113" causality="parameter" variability="fixed" initial="exact" description="Brake pedal the driver holds while stopped at v_ref = 0">
      <Real start="0.2" min="0" max="1"/>
    </ScalarVariable>
    <!-- 32 --><ScalarVariable name="actuator_tau_s" valueReference="114" causality="parameter" variability="fixed" initial="exact" description="First-order lag of the tractive and brake forces behind the pedals (powertrain and brake response); 0 = immediate">
      <Real unit="s" start="0.15" min="0" max="10"/>
    </ScalarVariable>
    <!-- 33 --><ScalarVariable name="grade" valueReference="4" causality="input" variability="continuous" description="Road grade, rise over run as a fraction (0.05 = 5 %), positive uphill: adds m g sin(atan(grade)) to the road load">
      <Real start="0" min="-1" max="1"/>
    </ScalarVariable>
    <!-- 34 --><ScalarVariable name="a_ff" valueReference="5" causality="input" variability="continuous" description="Driver's feed-forward acceleration: the target acceleration as the driver anticipates it, smoothed and read ahead by the preview time (dynotools simulate sends the target acceleration smoothed over 0.25 s, 0.1 s ahead); 0 if not fed">
      <Real unit="m/s2" start="0" min="-100" max="100"/>
    </ScalarVariable>
    <!-- 35 --><ScalarVariable name="pedal_tau_s" valueReference="115" causality="parameter" variability="fixed" initial="exact" description="First-order lag of the pedal position behind the driver's command (pedal actuator or foot); 0 = immediate">
      <Real unit="s" start="0.05" min="0" max="10"/>
    </ScalarVariable>
    <!-- 36 --><ScalarVariable name="pedal_rate_max_per_s" valueReference="116" causality="parameter" variability="fixed" initial="exact" description="Largest pedal speed, full travel per second (accelerator and brake; a move from one pedal to the other passes 0)">
      <Real unit="1/s" start="4" min="0" max="1e+06"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="4"/>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
      <Unknown index="10"/>
      <Unknown index="11"/>
      <Unknown index="12"/>
      <Unknown index="13"/>
      <Unknown index="14"/>
      <Unknown index="15"/>
      <Unknown index="16"/>
      <Unknown index="17"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="4"/>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
      <Unknown index="10"/>
      <Unknown index="11"/>
      <Unknown index="12"/>
      <Unknown index="13"/>
      <Unknown index="14"/>
      <Unknown index="15"/>
      <Unknown index="16"/>
      <Unknown index="17"/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
