<?xml version="1.0" encoding="utf-8"?>
<!-- Thin objects over a floor: a 2 cm plate hovering 4 cm above the floor and a thin post
     standing on it, seen from above at an angle. -->
<scene version="3.0.0">
  <default name="spp" value="256"/>
  <default name="res" value="40"/>
  <default name="gap" value="0.04"/>
  <integrator type="transient_path">
    <integer name="max_depth" value="-1"/>
  </integrator>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <float name="near_clip" value="0.0001"/>
    <transform name="to_world">
      <lookat origin="1.2, 1.6, 2.4" target="0, 0.1, 0" up="0, 1, 0"/>
    </transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="transient_hdr_film">
      <integer name="width" value="$res"/>
      <integer name="height" value="$res"/>
      <integer name="temporal_bins" value="700"/>
      <float name="start_opl" value="4.0"/>
      <float name="bin_width_opl" value="0.01"/>
      <rfilter type="box"/>
    </film>
  </sensor>
  <bsdf type="diffuse" id="floor"><rgb name="reflectance" value="0.7"/></bsdf>
  <bsdf type="diffuse" id="obj"><rgb name="reflectance" value="0.8"/></bsdf>
  <shape type="rectangle">
    <transform name="to_world"><rotate x="1" angle="-90"/><scale value="1.5"/></transform>
    <ref id="floor"/>
  </shape>
  <!-- the plate: x in [-0.5, 0.3], y in [gap, gap + 0.02], z in [-0.4, 0.3] -->
  <shape type="cube">
    <transform name="to_world">
      <scale x="0.4" y="0.01" z="0.35"/>
      <translate x="-0.1" y="0.01" z="-0.05"/>
      <translate y="$gap"/>
    </transform>
    <ref id="obj"/>
  </shape>
  <!-- the post: 3 cm square, 0.8 tall, standing on the floor in front of the plate -->
  <shape type="cube">
    <transform name="to_world">
      <scale x="0.015" y="0.4" z="0.015"/>
      <translate x="0.5" y="0.4" z="0.45"/>
    </transform>
    <ref id="obj"/>
  </shape>
  <emitter type="point">
    <point name="position" x="1.2" y="1.6" z="2.4"/>
    <rgb name="intensity" value="1, 1, 1"/>
  </emitter>
</scene>
