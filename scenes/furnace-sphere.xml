<?xml version="1.0" encoding="utf-8"?>
<!-- A furnace: a sphere of radius 1 about the origin seen from inside. The
     globe primitive (radius 0.5, 360 triangles, wound outwards) is scaled by
     -2 in x and 2 in y and z: the mirror keeps each triangle's vertex order,
     so its normal (v1-v0)x(v2-v0) turns to point inwards, towards the centre.
     The globe is closed, so the mirrored one is a closed enclosure facing in.
     Uniform material: emission 1 and reflectivity 0.5 everywhere, so the exact
     solution is B = E / (1 - rho) = 2 on every patch (inside a sphere
     F_ij = A_j / A_total). -->
<scene>
  <head>
    <camera eye="0,0,.9" target="0,0,0" up="0,1,0" fov="90"/>
    <objectdef name="sphere">
      <globe emission="1,1,1" reflectivity=".5,.5,.5"/>
    </objectdef>
  </head>
  <body>
    <scale dx="-2" dy="2" dz="2">
      <object name="sphere"/>
    </scale>
  </body>
</scene>
