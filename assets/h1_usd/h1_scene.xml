<mujoco model="h1_scene">
  <compiler angle="radian"/>

  <option timestep="0.005"/>

  <size nkey="1"/>

  <visual>
    <global azimuth="160" elevation="-20"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.6 0.6 0.6"/>
  </visual>

  <asset>
    <texture type="skybox" colorspace="auto" name="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" colorspace="auto" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texrepeat="5 5" texuniform="true" reflectance="0.2"/>
  </asset>

  <worldbody>
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane"/>
    <light name="sun" pos="0 0 3.5" type="directional"/>
    <light name="spot" pos="0 -2 4" dir="0 0.371391 -0.928477" cutoff="60"/>
    <body name="pelvis" pos="0 0 1.03423">
      <inertial pos="-0.0002 4e-05 -0.04522" quat="0.498303 0.499454 -0.500496 0.501741" mass="5.39" diaginertia="0.0490211 0.0445821 0.00824619"/>
      <joint name="floating_base" type="free"/>
      <body name="left_hip_yaw_link" pos="0 0.0875 -0.1742">
        <inertial pos="-0.04923 0.0001 0.0072" quat="0.69699 0.219193 0.233287 0.641667" mass="2.244" diaginertia="0.00304494 0.00296885 0.00189201"/>
        <joint name="left_hip_yaw" range="-0.43 0.43" armature="0.1" damping="1" limited="true"/>
        <geom name="left_hip_yaw_link_geom0" size="0.06 0.035" pos="-0.067 0 0" quat="0.707123 0 0.70709 0" type="cylinder" group="1" rgba="0.35 0.38 0.42 1"/>
        <body name="left_hip_roll_link" pos="0.039468 0 0">
          <inertial pos="-0.0058 -0.00319 -9e-05" quat="0.0438242 0.70721 -0.0729075 0.701867" mass="2.232" diaginertia="0.00243264 0.00225325 0.00205492"/>
          <joint name="left_hip_roll" range="-0.43 0.43" armature="0.1" damping="1" axis="1 0 0" limited="true"/>
          <geom name="left_hip_roll_link_geom0" size="0.05 0.03" pos="0 -0.02 0" quat="0.707107 0.707107 0 0" type="cylinder" group="1" rgba="0.35 0.38 0.42 1"/>
          <body name="left_hip_pitch_link" pos="0 0.11536 0">
            <inertial pos="0.00746 -0.02346 -0.08193" quat="0.979828 0.0513522 -0.0169854 -0.192382" mass="4.152" diaginertia="0.0829503 0.0821457 0.00510909"/>
            <joint name="left_hip_pitch" range="-1.57 1.57" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
            <geom name="left_hip_pitch_link_geom0" size="0.03 0.21095" pos="0 0 -0.19" quat="0.047458 0 0.998873 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
            <geom name="left_hip_pitch_link_geom1" size="0.03 0.21" pos="0.02 0 -0.19" quat="0 1 0 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
            <geom name="left_hip_pitch_link_geom2" size="0.05 0.02" pos="0 -0.07 0" quat="0.707107 0.707107 0 0" type="cylinder" group="1" rgba="0.35 0.38 0.42 1"/>
            <body name="left_knee_link" pos="0 0 -0.4">
              <inertial pos="-0.00136 -0.00512 -0.1384" quat="0.626132 -0.034227 -0.0416277 0.777852" mass="1.721" diaginertia="0.0125237 0.0123104 0.0019428"/>
              <joint name="left_knee" range="-0.26 2.05" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
              <geom name="left_knee_link_geom0" size="0.025 0.2" pos="0.02 0 -0.2" quat="0 1 0 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
              <geom name="left_knee_link_geom1" size="0.05" pos="0 0 -0.115" group="1" rgba="0.35 0.38 0.42 1"/>
              <body name="left_ankle_link" pos="0 0 -0.4">
                <inertial pos="0.06722 0.00015 -0.04497" quat="0.489101 0.503197 0.565782 0.432972" mass="0.446" diaginertia="0.00220848 0.00218961 0.000214202"/>
                <joint name="left_ankle" range="-0.87 0.52" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
                <geom name="left_ankle_link_geom0" size="0.014 0.0280446" pos="-0.0075 0 -0.0505" quat="0.633989 0 -0.773342 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
                <geom name="left_ankle_link_geom1" size="0.014 0.0478174" pos="0.0675 0 -0.0505" quat="0.746666 0 -0.665199 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
                <geom name="left_ankle_link_geom2" size="0.014 0.03" pos="0.14 0 -0.056" quat="0.707107 0.707107 0 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
                <site name="left_foot" size="0.01" pos="0.05 0 -0.056" group="4"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="right_hip_yaw_link" pos="0 -0.0875 -0.1742">
        <inertial pos="-0.04923 -0.0001 0.0072" quat="0.641667 0.233287 0.219193 0.69699" mass="2.244" diaginertia="0.00304494 0.00296885 0.00189201"/>
        <joint name="right_hip_yaw" range="-0.43 0.43" armature="0.1" damping="1" limited="true"/>
        <geom name="right_hip_yaw_link_geom0" size="0.06 0.035" pos="-0.067 0 0" quat="0.707123 0 0.70709 0" type="cylinder" group="1" rgba="0.35 0.38 0.42 1"/>
        <body name="right_hip_roll_link" pos="0.039468 0 0">
          <inertial pos="-0.0058 0.00319 -9e-05" quat="-0.0438242 0.70721 0.0729075 0.701867" mass="2.232" diaginertia="0.00243264 0.00225325 0.00205492"/>
          <joint name="right_hip_roll" range="-0.43 0.43" armature="0.1" damping="1" axis="1 0 0" limited="true"/>
          <geom name="right_hip_roll_link_geom0" size="0.05 0.03" pos="0 0.02 0" quat="0.707107 0.707107 0 0" type="cylinder" group="1" rgba="0.35 0.38 0.42 1"/>
          <body name="right_hip_pitch_link" pos="0 -0.11536 0">
            <inertial pos="0.00746 0.02346 -0.08193" quat="0.979828 -0.0513522 -0.0169854 0.192382" mass="4.152" diaginertia="0.0829503 0.0821457 0.00510909"/>
            <joint name="right_hip_pitch" range="-1.57 1.57" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
            <geom name="right_hip_pitch_link_geom0" size="0.03 0.21095" pos="0 0 -0.19" quat="0.047458 0 0.998873 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
            <geom name="right_hip_pitch_link_geom1" size="0.03 0.21" pos="0.02 0 -0.19" quat="0 1 0 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
            <geom name="right_hip_pitch_link_geom2" size="0.05 0.02" pos="0 0.07 0" quat="0.707107 0.707107 0 0" type="cylinder" group="1" rgba="0.35 0.38 0.42 1"/>
            <body name="right_knee_link" pos="0 0 -0.4">
              <inertial pos="-0.00136 0.00512 -0.1384" quat="0.777852 -0.0416277 -0.034227 0.626132" mass="1.721" diaginertia="0.0125237 0.0123104 0.0019428"/>
              <joint name="right_knee" range="-0.26 2.05" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
              <geom name="right_knee_link_geom0" size="0.025 0.2" pos="0.02 0 -0.2" quat="0 1 0 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
              <geom name="right_knee_link_geom1" size="0.05" pos="0 0 -0.115" group="1" rgba="0.35 0.38 0.42 1"/>
              <body name="right_ankle_link" pos="0 0 -0.4">
                <inertial pos="0.06722 -0.00015 -0.04497" quat="0.432972 0.565782 0.503197 0.489101" mass="0.446" diaginertia="0.00220848 0.00218961 0.000214202"/>
                <joint name="right_ankle" range="-0.87 0.52" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
                <geom name="right_ankle_link_geom0" size="0.014 0.0280446" pos="-0.0075 0 -0.0505" quat="0.633989 0 -0.773342 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
                <geom name="right_ankle_link_geom1" size="0.014 0.0478174" pos="0.0675 0 -0.0505" quat="0.746666 0 -0.665199 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
                <geom name="right_ankle_link_geom2" size="0.014 0.03" pos="0.14 0 -0.056" quat="0.707107 0.707107 0 0" type="capsule" group="1" rgba="0.35 0.38 0.42 1"/>
                <site name="right_foot" size="0.01" pos="0.05 0 -0.056" group="4"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="torso_link">
        <inertial pos="0.000489 0.002797 0.20484" quat="0.999989 -0.00130808 -0.00282289 -0.00349105" mass="17.789" diaginertia="0.487315 0.409628 0.127837"/>
        <joint name="torso" range="-2.35 2.35" armature="0.1" damping="1" limited="true"/>
        <geom name="head" size="0.06 0.04" pos="0.05 0 0.64" type="capsule" group="1" rgba="0.8 0.8 0.82 1"/>
        <geom name="helmet" size="0.073" pos="0.045 0 0.68" group="1" rgba="0.8 0.8 0.82 1"/>
        <geom name="torso" size="0.07 0.1 0.22" pos="0 0 0.25" type="box" group="1" rgba="0.8 0.8 0.82 1"/>
        <geom name="hip" size="0.05 0.1" pos="0 0 -0.05" quat="0.707107 0.707107 0 0" type="capsule" group="1" rgba="0.8 0.8 0.82 1"/>
        <site name="imu" size="0.01" pos="-0.04452 -0.01891 0.27756" group="4"/>
        <body name="left_shoulder_pitch_link" pos="0.0055 0.15535 0.42999" quat="0.976296 0.216438 0 0">
          <inertial pos="0.005045 0.053657 -0.015715" quat="0.814858 0.579236 -0.0201072 -0.00936488" mass="1.033" diaginertia="0.00129936 0.000987113 0.000858198"/>
          <joint name="left_shoulder_pitch" range="-2.87 2.87" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
          <body name="left_shoulder_roll_link" pos="-0.0055 0.0565 -0.0165" quat="0.976296 -0.216438 0 0">
            <inertial pos="0.000679 0.00115 -0.094076" quat="0.732491 0.00917179 0.0766656 0.676384" mass="0.793" diaginertia="0.00170388 0.00158256 0.00100336"/>
            <joint name="left_shoulder_roll" range="-0.34 3.11" armature="0.1" damping="1" axis="1 0 0" limited="true"/>
            <geom name="left_shoulder" size="0.04 0.0423792" pos="0 -0.03 -0.006" quat="0.815583 -0.57864 0 0" type="capsule" group="1" rgba="0.55 0.58 0.62 1"/>
            <body name="left_shoulder_yaw_link" pos="0 0 -0.1343">
              <inertial pos="0.01365 0.002767 -0.16266" quat="0.703042 -0.0331229 -0.0473362 0.708798" mass="0.839" diaginertia="0.00408038 0.00370367 0.000622687"/>
              <joint name="left_shoulder_yaw" range="-1.3 4.45" armature="0.1" damping="1" limited="true"/>
              <geom name="left_shoulder_yaw_link_geom0" size="0.03 0.175" pos="0 0 -0.025" type="capsule" group="1" rgba="0.55 0.58 0.62 1"/>
              <body name="left_elbow_link" pos="0.0185 0 -0.198">
                <inertial pos="0.15908 -0.000144 -0.015776" quat="0.0765232 0.720327 0.0853116 0.684102" mass="0.669" diaginertia="0.00601829 0.00600579 0.000408305"/>
                <joint name="left_elbow" range="-1.25 2.61" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
                <geom name="left_elbow_link_geom0" size="0.025 0.140201" pos="0.14 0 -0.0075" quat="0.725774 0 -0.687934 0" type="capsule" group="1" rgba="0.55 0.58 0.62 1"/>
                <geom name="left_elbow_link_geom1" size="0.033" pos="0.28 0 -0.015" group="1" rgba="0.55 0.58 0.62 1"/>
                <site name="left_hand" size="0.01" pos="0.28 0 -0.015" group="4"/>
              </body>
            </body>
          </body>
        </body>
        <body name="right_shoulder_pitch_link" pos="0.0055 -0.15535 0.42999" quat="0.976296 -0.216438 0 0">
          <inertial pos="0.005045 -0.053657 -0.015715" quat="0.579236 0.814858 0.00936488 0.0201072" mass="1.033" diaginertia="0.00129936 0.000987113 0.000858198"/>
          <joint name="right_shoulder_pitch" range="-2.87 2.87" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
          <body name="right_shoulder_roll_link" pos="-0.0055 -0.0565 -0.0165" quat="0.976296 0.216438 0 0">
            <inertial pos="0.000679 -0.00115 -0.094076" quat="0.676384 0.0766656 0.00917179 0.732491" mass="0.793" diaginertia="0.00170388 0.00158256 0.00100336"/>
            <joint name="right_shoulder_roll" range="-3.11 0.34" armature="0.1" damping="1" axis="1 0 0" limited="true"/>
            <geom name="right_shoulder" size="0.04 0.0423792" pos="0 0.03 -0.006" quat="0.815583 0.57864 0 0" type="capsule" group="1" rgba="0.55 0.58 0.62 1"/>
            <body name="right_shoulder_yaw_link" pos="0 0 -0.1343">
              <inertial pos="0.01365 -0.002767 -0.16266" quat="0.708798 -0.0473362 -0.0331229 0.703042" mass="0.839" diaginertia="0.00408038 0.00370367 0.000622687"/>
              <joint name="right_shoulder_yaw" range="-4.45 1.3" armature="0.1" damping="1" limited="true"/>
              <geom name="right_shoulder_yaw_link_geom0" size="0.03 0.175" pos="0 0 -0.025" type="capsule" group="1" rgba="0.55 0.58 0.62 1"/>
              <body name="right_elbow_link" pos="0.0185 0 -0.198">
                <inertial pos="0.15908 0.000144 -0.015776" quat="-0.0765232 0.720327 -0.0853116 0.684102" mass="0.669" diaginertia="0.00601829 0.00600579 0.000408305"/>
                <joint name="right_elbow" range="-1.25 2.61" armature="0.1" damping="1" axis="0 1 0" limited="true"/>
                <geom name="right_elbow_link_geom0" size="0.025 0.140201" pos="0.14 0 -0.0075" quat="0.725774 0 -0.687934 0" type="capsule" group="1" rgba="0.55 0.58 0.62 1"/>
                <geom name="right_elbow_link_geom1" size="0.033" pos="0.28 0 -0.015" group="1" rgba="0.55 0.58 0.62 1"/>
                <site name="right_hand" size="0.01" pos="0.28 0 -0.015" group="4"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="torso_link" body2="left_shoulder_roll_link"/>
    <exclude body1="torso_link" body2="right_shoulder_roll_link"/>
  </contact>

  <actuator>
    <general name="left_hip_yaw" joint="left_hip_yaw" ctrlrange="-200 200" ctrllimited="true"/>
    <general name="left_hip_roll" joint="left_hip_roll" ctrlrange="-200 200" ctrllimited="true"/>
    <general name="left_hip_pitch" joint="left_hip_pitch" ctrlrange="-200 200" ctrllimited="true"/>
    <general name="left_knee" joint="left_knee" ctrlrange="-300 300" ctrllimited="true"/>
    <general name="left_ankle" joint="left_ankle" ctrlrange="-40 40" ctrllimited="true"/>
    <general name="right_hip_yaw" joint="right_hip_yaw" ctrlrange="-200 200" ctrllimited="true"/>
    <general name="right_hip_roll" joint="right_hip_roll" ctrlrange="-200 200" ctrllimited="true"/>
    <general name="right_hip_pitch" joint="right_hip_pitch" ctrlrange="-200 200" ctrllimited="true"/>
    <general name="right_knee" joint="right_knee" ctrlrange="-300 300" ctrllimited="true"/>
    <general name="right_ankle" joint="right_ankle" ctrlrange="-40 40" ctrllimited="true"/>
    <general name="torso" joint="torso" ctrlrange="-200 200" ctrllimited="true"/>
    <general name="left_shoulder_pitch" joint="left_shoulder_pitch" ctrlrange="-40 40" ctrllimited="true"/>
    <general name="left_shoulder_roll" joint="left_shoulder_roll" ctrlrange="-40 40" ctrllimited="true"/>
    <general name="left_shoulder_yaw" joint="left_shoulder_yaw" ctrlrange="-18 18" ctrllimited="true"/>
    <general name="left_elbow" joint="left_elbow" ctrlrange="-18 18" ctrllimited="true"/>
    <general name="right_shoulder_pitch" joint="right_shoulder_pitch" ctrlrange="-40 40" ctrllimited="true"/>
    <general name="right_shoulder_roll" joint="right_shoulder_roll" ctrlrange="-40 40" ctrllimited="true"/>
    <general name="right_shoulder_yaw" joint="right_shoulder_yaw" ctrlrange="-18 18" ctrllimited="true"/>
    <general name="right_elbow" joint="right_elbow" ctrlrange="-18 18" ctrllimited="true"/>
  </actuator>

  <keyframe>
    <key name="stand" qpos="0 0 1.03423 1 0 0 0 0 0 -0.1 0.3 -0.2 0 0 -0.1 0.3 -0.2 0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
