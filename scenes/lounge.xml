<?xml version="1.0" encoding="utf-8"?>
<!-- A lounge: a closed room [-4,4] x [0,3] x [-3,3] (y up), six walls facing
     in, written in world coordinates so that neighbouring walls share their
     corners exactly. Inside: a table (cuboid top on four barrel legs) with a
     teapot on it, a bookshelf, a floor lamp (cuboid foot, barrel pole,
     emitting globe shade), an emitting cuboid panel under the ceiling, a ball
     (globe), a log (barrel lying along z, turned about x), a plank leaning on
     the right wall (turned about z), and a box tipped over an edge by a
     rotation about a direction off the axes (Euler z, y, x as in 2007). Every
     primitive (cuboid, barrel, globe, teapot) and every transform (translate,
     rotate about x, y, z and a diagonal, scale, shear) is used. shear is
     accepted and ignored, as in the 2007 program, so the bookshelf it wraps
     stands as if it were absent. -->
<scene>
  <head>
    <camera eye="0,1.6,2.9" target="0,.9,-1" up="0,1,0" fov="60"/>
    <objectdef name="room">
      <triangleset name="floor" reflectivity=".55,.4,.25">
        <triangle>
          <vertex x="-4" y="0" z="-3"/>
          <vertex x="-4" y="0" z="3"/>
          <vertex x="4" y="0" z="-3"/>
        </triangle>
        <trianglenext>
          <vertex x="4" y="0" z="3"/>
        </trianglenext>
      </triangleset>
      <triangleset name="ceiling" reflectivity=".85,.85,.85">
        <triangle>
          <vertex x="-4" y="3" z="-3"/>
          <vertex x="4" y="3" z="-3"/>
          <vertex x="-4" y="3" z="3"/>
        </triangle>
        <trianglenext>
          <vertex x="4" y="3" z="3"/>
        </trianglenext>
      </triangleset>
      <triangleset name="back-wall" reflectivity=".7,.7,.75">
        <triangle>
          <vertex x="-4" y="0" z="-3"/>
          <vertex x="4" y="0" z="-3"/>
          <vertex x="-4" y="3" z="-3"/>
        </triangle>
        <trianglenext>
          <vertex x="4" y="3" z="-3"/>
        </trianglenext>
      </triangleset>
      <triangleset name="front-wall" reflectivity=".8,.8,.8">
        <triangle>
          <vertex x="-4" y="0" z="3"/>
          <vertex x="-4" y="3" z="3"/>
          <vertex x="4" y="0" z="3"/>
        </triangle>
        <trianglenext>
          <vertex x="4" y="3" z="3"/>
        </trianglenext>
      </triangleset>
      <triangleset name="left-wall" reflectivity=".75,.55,.5">
        <triangle>
          <vertex x="-4" y="0" z="-3"/>
          <vertex x="-4" y="3" z="-3"/>
          <vertex x="-4" y="0" z="3"/>
        </triangle>
        <trianglenext>
          <vertex x="-4" y="3" z="3"/>
        </trianglenext>
      </triangleset>
      <triangleset name="right-wall" reflectivity=".5,.65,.7">
        <triangle>
          <vertex x="4" y="0" z="-3"/>
          <vertex x="4" y="0" z="3"/>
          <vertex x="4" y="3" z="-3"/>
        </triangle>
        <trianglenext>
          <vertex x="4" y="3" z="3"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="panel-light">
      <cuboid emission="10,10,9.5" reflectivity=".8,.8,.8"/>
    </objectdef>
    <objectdef name="shade">
      <globe emission="5,4.4,3.4" reflectivity=".8,.8,.7"/>
    </objectdef>
    <objectdef name="metal">
      <barrel reflectivity=".3,.3,.32"/>
    </objectdef>
    <objectdef name="lamp-foot">
      <cuboid reflectivity=".3,.3,.32"/>
    </objectdef>
    <objectdef name="wood">
      <cuboid reflectivity=".6,.42,.25"/>
    </objectdef>
    <objectdef name="table-leg">
      <barrel reflectivity=".6,.42,.25"/>
    </objectdef>
    <objectdef name="teapot">
      <teapot reflectivity=".8,.8,.1"/>
    </objectdef>
    <objectdef name="ball">
      <globe reflectivity=".8,.12,.1"/>
    </objectdef>
    <objectdef name="log">
      <barrel reflectivity=".45,.3,.15"/>
    </objectdef>
    <objectdef name="box">
      <cuboid reflectivity=".2,.5,.8"/>
    </objectdef>
    <objectdef name="shelf">
      <cuboid reflectivity=".9,.88,.8"/>
    </objectdef>
  </head>
  <body>
    <object name="room"/>
    <!-- ceiling panel: 1.2 x 0.05 x 1.2, 5 mm below the ceiling -->
    <translate dy="2.97">
      <scale dx="1.2" dy=".05" dz="1.2">
        <object name="panel-light"/>
      </scale>
    </translate>
    <!-- floor lamp in the back right corner -->
    <translate dx="3" dz="-2">
      <translate dy=".02">
        <scale dx=".4" dy=".04" dz=".4">
          <object name="lamp-foot"/>
        </scale>
      </translate>
      <translate dy=".79">
        <scale dx=".06" dy="1.5" dz=".06">
          <object name="metal"/>
        </scale>
      </translate>
      <translate dy="1.74">
        <scale dx=".4" dy=".4" dz=".4">
          <object name="shade"/>
        </scale>
      </translate>
    </translate>
    <!-- table: top 1.6 x 0.06 x 0.9 with its surface at y = 0.75 -->
    <translate dx="-1" dz="-1">
      <translate dy=".72">
        <scale dx="1.6" dy=".06" dz=".9">
          <object name="wood"/>
        </scale>
      </translate>
      <scale dx=".08" dy=".69" dz=".08">
        <translate dx="-8.75" dy=".5" dz="-4.375">
          <object name="table-leg"/>
        </translate>
        <translate dx="8.75" dy=".5" dz="-4.375">
          <object name="table-leg"/>
        </translate>
        <translate dx="-8.75" dy=".5" dz="4.375">
          <object name="table-leg"/>
        </translate>
        <translate dx="8.75" dy=".5" dz="4.375">
          <object name="table-leg"/>
        </translate>
      </scale>
      <!-- the teapot, 0.15 of its size, turned 30 degrees about y -->
      <translate dy=".75">
        <rotate angle="-30" dy="1">
          <scale dx=".15" dy=".15" dz=".15">
            <object name="teapot"/>
          </scale>
        </rotate>
      </translate>
    </translate>
    <!-- bookshelf against the back wall, wrapped in an (ignored) shear -->
    <translate dx="-2.6" dy="1" dz="-2.8">
      <shear dx=".2">
        <scale dx="1.6" dy="2" dz=".35">
          <object name="shelf"/>
        </scale>
      </shear>
    </translate>
    <!-- a ball on the floor -->
    <translate dx="1.5" dy=".25" dz=".8">
      <scale dx=".5" dy=".5" dz=".5">
        <object name="ball"/>
      </scale>
    </translate>
    <!-- a log lying along z: a barrel turned 90 degrees about x -->
    <translate dx="-3" dy=".15" dz="1.5">
      <rotate angle="90" dx="1">
        <scale dx=".3" dy="1.2" dz=".3">
          <object name="log"/>
        </scale>
      </rotate>
    </translate>
    <!-- a plank leaning on the right wall: its top turned 10 degrees
         towards +x about z -->
    <translate dx="3.8" dy=".99" dz=".5">
      <rotate angle="-10" dz="1">
        <scale dx=".04" dy="2" dz=".3">
          <object name="wood"/>
        </scale>
      </rotate>
    </translate>
    <!-- a box tipped by 45 degrees about the direction (1,0,1): Euler
         45/sqrt(2) = 31.8 degrees about z, then as much about x;
         it stands on one corner, 1 mm above the floor -->
    <translate dx=".8" dy=".51" dz="-1.6">
      <rotate angle="45" dx="1" dz="1">
        <scale dx=".6" dy=".6" dz=".6">
          <object name="box"/>
        </scale>
      </rotate>
    </translate>
  </body>
</scene>
