<?xml version="1.0" encoding="utf-8"?>
<!-- Two diffuse planes meeting at a concave crease along the world Y axis, opening angle 180 − 2·$half
     degrees (the floor-less "V" of two walls), seen from inside the opening. -->
<scene version="3.0.0">
  <default name="spp" value="256"/>
  <default name="res" value="40"/>
  <default name="half" value="45"/>
  <default name="albedo" value="0.8"/>
  <default name="cx" value="0.4"/>
  <default name="cy" value="0.5"/>
  <default name="cz" value="3.0"/>
  <integrator type="transient_path">
    <integer name="max_depth" value="-1"/>
  </integrator>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <float name="near_clip" value="0.0001"/>
    <transform name="to_world">
      <lookat origin="$cx, $cy, $cz" target="0, 0, 0" up="0, 1, 0"/>
    </transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="transient_hdr_film">
      <integer name="width" value="$res"/>
      <integer name="height" value="$res"/>
      <integer name="temporal_bins" value="600"/>
      <float name="start_opl" value="5.0"/>
      <float name="bin_width_opl" value="0.01"/>
      <rfilter type="box"/>
    </film>
  </sensor>
  <bsdf type="diffuse" id="mat"><rgb name="reflectance" value="$albedo"/></bsdf>
  <!-- Each wall: the unit rectangle in local XY (normal +Z) moved so that its edge x = -1 lies on
       the crease (the Y axis), then turned about Y by ∓half toward the camera (a concave crease). -->
  <shape type="rectangle">
    <transform name="to_world">
      <translate x="1"/>
      <rotate y="1" angle="-$half"/>
    </transform>
    <ref id="mat"/>
  </shape>
  <shape type="rectangle">
    <transform name="to_world">
      <translate x="-1"/>
      <rotate y="1" angle="$half"/>
    </transform>
    <ref id="mat"/>
  </shape>
  <emitter type="point">
    <point name="position" x="$cx" y="$cy" z="$cz"/>
    <rgb name="intensity" value="1, 1, 1"/>
  </emitter>
</scene>
