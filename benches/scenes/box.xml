<?xml version="1.0" encoding="utf-8"?>
<!-- The inside of a closed box [-1, 1]^3 (six diffuse walls facing inward), the camera and its
     point light inside near one wall, looking at the far lower corner: three creases and a
     trihedral corner, with strong interreflection. -->
<scene version="3.0.0">
  <default name="spp" value="256"/>
  <default name="res" value="40"/>
  <default name="albedo" value="0.6"/>
  <integrator type="transient_path">
    <integer name="max_depth" value="-1"/>
  </integrator>
  <sensor type="perspective">
    <float name="fov" value="60"/>
    <float name="near_clip" value="0.0001"/>
    <transform name="to_world">
      <lookat origin="0.5, 0.3, 0.9" target="-0.7, -0.6, -1" up="0, 1, 0"/>
    </transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="transient_hdr_film">
      <integer name="width" value="$res"/>
      <integer name="height" value="$res"/>
      <integer name="temporal_bins" value="800"/>
      <float name="start_opl" value="1.0"/>
      <float name="bin_width_opl" value="0.01"/>
      <rfilter type="box"/>
    </film>
  </sensor>
  <bsdf type="diffuse" id="mat"><rgb name="reflectance" value="$albedo"/></bsdf>
  <!-- back z = -1, normal +Z -->
  <shape type="rectangle"><transform name="to_world"><translate z="-1"/></transform><ref id="mat"/></shape>
  <!-- front z = 1, normal -Z -->
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="180"/><translate z="1"/></transform><ref id="mat"/></shape>
  <!-- floor y = -1, normal +Y -->
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><translate y="-1"/></transform><ref id="mat"/></shape>
  <!-- ceiling y = 1, normal -Y -->
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><translate y="1"/></transform><ref id="mat"/></shape>
  <!-- left x = -1, normal +X -->
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="90"/><translate x="-1"/></transform><ref id="mat"/></shape>
  <!-- right x = 1, normal -X -->
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="-90"/><translate x="1"/></transform><ref id="mat"/></shape>
  <emitter type="point">
    <point name="position" x="0.5" y="0.3" z="0.9"/>
    <rgb name="intensity" value="1, 1, 1"/>
  </emitter>
</scene>
