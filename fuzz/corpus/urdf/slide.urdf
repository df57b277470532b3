<robot name="slide"><link name="base"/><link name="c"/><link name="a"/><link name="t"/>
<joint name="rail" type="prismatic"><parent link="base"/><child link="c"/><origin xyz="0 0 0.5" rpy="0.1 0 0"/><axis xyz="1 0 0"/><limit lower="-0.3" upper="0.3" effort="1" velocity="1"/></joint>
<joint name="spin" type="continuous"><parent link="c"/><child link="a"/><axis xyz="0 0 1"/></joint>
<joint name="tj" type="fixed"><parent link="a"/><child link="t"/><origin xyz="0.2 0 0"/></joint></robot>
